# Your own Vive recordings: <directory>/<skill name>/*.csv in the torchcgmm.perception format.
#   python recipes/skill_transfer.py data=recordings data.directory=/path/to/recordings
defaults:
  - recordings_schema     # torchcgmm/apps/configs.py: keys and types checked at composition
  - _self_
kind: recordings
directory: ???
n_batch: 5
time_step: 0.016666666666666666
skills: null
names: null
n_demos: null
