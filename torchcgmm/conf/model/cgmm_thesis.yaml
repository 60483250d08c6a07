# The thesis's Alg. 2 exactly: the global initialisation (Cov(X) for every component) and the PCA
# frame update of Eqs. 4.6-4.7.
_target_: torchcgmm.CurvedGaussianMixture
n_components: 3
algorithm: full_em
frame_update: thesis
init_covariance: global
max_iter: 100
random_state: 0
