# LASA handwriting shapes drawn as skills (real human paths, 7 demos each; docs/concepts.md, "Data that ship offline").
defaults:
  - lasa_schema     # torchcgmm/apps/configs.py: keys and types checked at composition
  - _self_
kind: lasa
names: [GShape, Angle, Sshape, CShape, Worm]
n_batch: 4
time_step: 0.016666666666666666
skills: null
n_demos: null
directory: null
