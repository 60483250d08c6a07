# Every Ch. 4 data set (torchcgmm.datasets.DENSITY_DATASETS).
defaults:
  - density_schema     # torchcgmm/apps/configs.py: keys and types checked at composition
  - _self_
names: [gaussian_2d, curved_2d, gaussian_3d, curved_3d, glyph_6, glyph_O, glyph_R, spring, wine, diabetes, breast_cancer]
