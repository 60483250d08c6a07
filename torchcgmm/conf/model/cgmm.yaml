# CGMM, full EM ("FE" in the thesis's figures) with the profile frame update.
_target_: torchcgmm.CurvedGaussianMixture
n_components: 3
algorithm: full_em
frame_update: profile
max_iter: 100
random_state: 0
standardize: false   # true: fit each column standardised (docs/design_measurements.md, "Mixed column scales")
