# The curved and structured sets only (a quick check of the central claim).
defaults:
  - density_schema     # torchcgmm/apps/configs.py: keys and types checked at composition
  - _self_
names: [curved_2d, curved_3d, glyph_6, glyph_O, glyph_R, spring]
