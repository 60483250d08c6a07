# @package _global_
# Thesis Ch. 8 (skill_transfer recipe): ten skills, ~10 demos for batch learning and ~10 more
# arriving incrementally (Fig. 8.8), K = 4, the full reproduction on the Sawyer.
data:
  n_demos: 20
  n_batch: 10
model:
  n_components: 4
  max_iter: 100
