# CGMR and GMR predict time against the gmr package, side by side (float64, CPU).
defaults:
  - regression_speed_schema     # torchcgmm/apps/configs.py
  - _self_
n_queries: 1000
n_components: 10
n_features: 10
repeats: 7
random_state: 0
