# Fit a CGMM and a GMM on curved data and compare their BIC and log-likelihood.
# `python recipes/fit_mixtures.py n_components=4 data.path=my.csv`
defaults:
  - _self_

data:
  # null: the bundled bent clusters (900 × 2); else a CSV of samples, one row each
  path: null
  delimiter: ","
  skip_header: 0
  columns: null          # e.g. [0, 1] to keep only those columns

n_components: 3
random_state: 0
n_init: 1
max_iter: 200

models:
  CGMM:
    _target_: torchcgmm.CurvedGaussianMixture
    n_components: ${n_components}
    random_state: ${random_state}
    n_init: ${n_init}
    max_iter: ${max_iter}
  CGMM-thesis:             # the thesis's Alg. 2 exactly: global initialisation, PCA frame update
    _target_: torchcgmm.CurvedGaussianMixture
    n_components: ${n_components}
    frame_update: thesis
    init_covariance: global
    random_state: ${random_state}
    n_init: ${n_init}
    max_iter: ${max_iter}
  GMM:
    _target_: torchcgmm.GaussianMixture
    n_components: ${n_components}
    random_state: ${random_state}
    n_init: ${n_init}
    max_iter: ${max_iter}
