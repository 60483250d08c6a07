# Thesis Chs. 7-8: recognition on LASA (DTW pipeline and time-indexed) and on the ten synthetic
# skills, and lifelong learning (Figs. 8.5, 8.8).   python recipes/skill_recognition.py
defaults:
  - skill_recognition_schema     # torchcgmm/apps/configs.py
  - _self_
  - model@models.CGMM: cgmm
  - model@models.GMM: gmm
n_components: 4            # K=4: 97.4 % time-indexed with CGMM on the 26 regular LASA shapes (K=3: 96.2 %)
lasa: true
lasa_components: [3, 4, 5, 6]   # LASA recognition is also reported at each of these K
skills_batch: 10
skills_incremental: 10
docs_dir: docs
