# The curved and structured sets only (a quick check of the central claim).
names: [curved_2d, curved_3d, glyph_6, glyph_O, glyph_R, spring]
