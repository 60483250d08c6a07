# CGMM, EM + optimization ("EO"): flat EM for the first half of max_iter, then Alg. 1 steps.
_target_: torchcgmm.CurvedGaussianMixture
n_components: 3
algorithm: em_opt
frame_update: profile
max_iter: 100
random_state: 0
