_target_: torchcgmm.FuzzyGaussianMixture
n_components: 3
fuzziness: 2.0
max_iter: 100
random_state: 0
