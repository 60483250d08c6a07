# partial_fit throughput (d=10, K=8, CPU) and peak memory against the number of samples streamed.
defaults:
  - benchmark_online_schema     # torchcgmm/apps/configs.py
  - _self_
n_features: 10
n_components: 8
sequential_samples: 4000
per_call_samples: 500              # one partial_fit call per sample (a stream), CGMM and GMM
minibatch_size: 1000
timing_repeats: 3                  # the sequential and one-per-call rates: best of this many runs
minibatch_samples: [100000, 1000000]   # peak memory must stay flat between these
chunk: 10000
random_state: 0
output: benchmark_online.json
