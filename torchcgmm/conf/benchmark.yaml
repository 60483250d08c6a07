# Every speed claim as a ratio measured side by side in one run (float64, CPU):
#   python recipes/benchmark.py                 # the full grid (~15 min on 2 cores)
#   python recipes/benchmark.py preset=quick    # a minute
defaults:
  - benchmark_schema     # torchcgmm/apps/configs.py
  - _self_

preset: full
em:
  n_samples: [10000, 100000, 1000000]
  n_features: [3, 10]
  n_components: [6, 16]
  cgmm_max_samples: 100000    # CGMM timed up to this N (the profile update's cost grows with N)
  repeats: 3               # best of; N >= large_samples uses large_repeats
  short_iterations: 2      # one iteration = (time of long - time of short) / (long - short)
  long_iterations: 7
  small_samples: 10000     # N <= small_samples times small_long_iterations instead (a fit of a few ms)
  small_long_iterations: 22
  large_samples: 1000000
  large_repeats: 1
whole_fit: {n_samples: 100000, n_features: 10, n_components: 16, repeats: 3}   # fit from scratch, k-means included
curved_fit: {n_samples: 100000, n_features: 10, n_components: 16, flat_components: [16, 64, 128], repeats: 1}  # curved data: the GMM at more K
regression: {n_queries: 1000, n_components: 10, n_features: 10, repeats: 5,
             lasa: {names: null, n_components: [3, 6], n_steps: 100, n_train: 4}}
online: {n_features: 10, n_components: 8, sequential_samples: 2000, per_call_samples: 500, minibatch_size: 1000, minibatch_samples: [100000], timing_repeats: 3}
ik: {n_trajectories: 10, n_steps: 200, with_pytorch_kinematics: true}
random_state: 0
docs_dir: docs
write_docs: true
