# History / new splits of thesis Ch. 5: glyphs (regular = history, bold-only points = new)
# and the sensory stand-ins (seeded random split).
defaults:
  - online_schema     # torchcgmm/apps/configs.py: keys and types checked at composition
  - _self_
names: [glyph_6, glyph_O, glyph_R, wine, diabetes, breast_cancer]
new_fraction: 0.3
