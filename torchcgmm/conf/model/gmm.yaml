_target_: torchcgmm.GaussianMixture
n_components: 3
max_iter: 100
random_state: 0
