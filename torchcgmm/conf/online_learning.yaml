# Thesis Ch. 5: batch fit on the history, then sample-by-sample partial_fit with the new data.
#   python recipes/online_learning.py
#   python recipes/online_learning.py 'fuzziness=[null,1.2]' data.names=[glyph_6]
defaults:
  - online_learning_schema     # torchcgmm/apps/configs.py
  - _self_
  - model@models.CGMM: cgmm
  - model@models.GMM: gmm
  - data: online_default
  - experiment: null

n_components: 4
fuzziness: [null, 1.2, 2.0, 4.0]   # null: posterior memberships (the GMM always uses the posterior)
record_every: 10                   # samples between two RL measurements
random_state: 0
seed_check:                        # RL(X_new) and the history at seeds 0..n_seeds-1 (posterior memberships) on these sets
  names: [wine, diabetes]
  n_seeds: 10
docs_dir: docs
