defaults:
  - logger_schema     # torchcgmm/apps/configs.py: keys and types checked at composition
  - _self_
kind: none
path: null
