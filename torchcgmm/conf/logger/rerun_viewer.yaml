# Stream to a Rerun viewer started for the run and keep the file too (without a display: the file only).
defaults:
  - logger_schema     # torchcgmm/apps/configs.py: keys and types checked at composition
  - _self_
kind: viewer
path: skill_transfer.rrd
