# Thesis Ch. 8.3: CGMM-CGMR (each weighting), GMM-GMR, GMM-GPR and the gmr package on LASA.
#   python recipes/regression_accuracy.py
#   python recipes/regression_accuracy.py 'data.names=[GShape,Angle]' 'n_components=[3]'
defaults:
  - regression_accuracy_schema     # torchcgmm/apps/configs.py
  - _self_
  - data: regression_lasa
  - experiment: null

n_components: [2, 3, 4, 5, 6, 8]
bic_range: [2, 10]       # also every method at the size BIC chooses in this range (the main job's rule); null: skip
use_gmr_package: true
examples: [GShape, Angle, Sshape]
random_state: 0
docs_dir: docs
