# All 30 LASA shapes plus synthetic curved 3-D trajectories.
defaults:
  - regression_schema     # torchcgmm/apps/configs.py: keys and types checked at composition
  - _self_
names: null             # null: every LASA shape (torchcgmm.datasets.lasa_names())
synthetic: true
n_steps: 100            # demos resampled on normalised time
n_train: 4              # demos 0..3 train; the others are held out
