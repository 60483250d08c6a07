# Thesis Ch. 4: BIC against K (Fig. 4.1), log-likelihood against iteration (Fig. 4.4) and
# convergence against fuzziness (Fig. 4.5) for GMM, FGMM, CGMM full EM (FE) and EM+opt (EO).
#   python recipes/density_benchmark.py                          # default, a few minutes
#   python recipes/density_benchmark.py experiment=ch4_density  # the thesis's full grid
defaults:
  - density_benchmark_schema     # torchcgmm/apps/configs.py
  - _self_
  - model@models.GMM: gmm
  - model@models.FGMM: fgmm
  - model@models.FE: cgmm
  - model@models.EO: cgmm_eo
  - data: density_default
  - experiment: null      # presets override everything above (listed last)

n_components: [1, 2, 3, 4, 6]
max_iter: 100
fuzziness:
  values: [null, 1.05, 1.2, 1.5, 2.0, 3.0, 4.0]   # null: posterior memberships
  datasets: [curved_2d, glyph_6]
  max_iter: 100
docs_dir: docs            # figures go to <docs_dir>/figures, the summary to <docs_dir>/results
