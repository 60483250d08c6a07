# Time one EM iteration side by side: torchcgmm GMM and CGMM against scikit-learn (float64, CPU).
# `python recipes/benchmark_em.py` ; smaller: `python recipes/benchmark_em.py 'sizes=[[10000,3,6]]'`
defaults:
  - benchmark_em_schema     # torchcgmm/apps/configs.py
  - _self_

sizes:                   # [n_samples, n_features, n_components]
  - [100000, 10, 16]
  - [10000, 3, 6]
repeats: 3
short_iterations: 2
long_iterations: 7
random_state: 0
output: benchmark_em.json   # written in the Hydra run directory
