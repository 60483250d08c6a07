# CGMR and GMR predict time against the gmr package, side by side (float64, CPU).
defaults:
  - regression_speed_schema     # torchcgmm/apps/configs.py
  - _self_
n_queries: 1000
n_components: 10
n_features: 10
repeats: 7
lasa:                  # CGMR fit + predict against GMR's on LASA shapes (both parts timed)
  names: null          # null: all 30
  n_components: [3, 6]
  n_steps: 100
  n_train: 4
random_state: 0
