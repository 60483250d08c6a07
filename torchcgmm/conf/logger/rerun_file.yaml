# Write a Rerun recording into the run directory (open it with `rerun skill_transfer.rrd`).
defaults:
  - logger_schema     # torchcgmm/apps/configs.py: keys and types checked at composition
  - _self_
kind: file
path: skill_transfer.rrd
