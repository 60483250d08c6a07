# The regressor that matches the model: CGMR for a CGMM, GMR for a GMM.
auto: true
