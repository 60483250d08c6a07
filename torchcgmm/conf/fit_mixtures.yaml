# Fit a CGMM and a GMM on curved data and compare their BIC and log-likelihood.
# `python recipes/fit_mixtures.py n_components=4 data.path=my.csv`
defaults:
  - fit_mixtures_schema     # torchcgmm/apps/configs.py
  - model@models.CGMM: cgmm
  - model@models.CGMM_thesis: cgmm_thesis
  - model@models.GMM: gmm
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

# The model/ group's estimators, with this recipe's shared settings.
models:
  CGMM:
    n_components: ${n_components}
    random_state: ${random_state}
    n_init: ${n_init}
    max_iter: ${max_iter}
  CGMM_thesis:
    n_components: ${n_components}
    random_state: ${random_state}
    n_init: ${n_init}
    max_iter: ${max_iter}
  GMM:
    n_components: ${n_components}
    random_state: ${random_state}
    n_init: ${n_init}
    max_iter: ${max_iter}
