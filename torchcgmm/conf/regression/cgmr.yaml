# CGMR (Alg. 5) on a CGMM; the closed-form ridge solver and the Laplace weighting.
_target_: torchcgmm.CGMR
weighting: laplace
solver: exact
