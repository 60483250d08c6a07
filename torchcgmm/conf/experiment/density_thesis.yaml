# @package _global_
# The thesis's grid: K = 1..10, 200 iterations (EO: 100 flat + 100 curved).
n_components: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
max_iter: 200
fuzziness:
  max_iter: 200
