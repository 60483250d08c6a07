# The main job: demonstrations -> perception -> DTW -> CGMM per skill -> recognition and
# incremental learning -> CGMR -> Sawyer null-space IK -> metrics, every stage on Rerun.
#   python recipes/skill_transfer.py
#   python recipes/skill_transfer.py -m model=cgmm,gmm model.n_components=2,3,4
#   python recipes/skill_transfer.py data=lasa logger=none
#   python recipes/skill_transfer.py data=recordings data.directory=/path/to/my/recordings
defaults:
  - skill_transfer_schema     # torchcgmm/apps/configs.py
  - model: cgmm
  - regression: auto
  - data: synthetic_skills
  - robot: sawyer
  - logger: rerun_file
  - _self_
  - experiment: null

model:
  n_components: auto      # each skill's size by BIC (thesis Ch. 4) over selection.n_components_range; or an int
  max_iter: 60
selection:
  n_components_range: [2, 10]
random_state: 0
figures: true

hydra:
  callbacks:
    sweep_summary:        # after a -m sweep: summary.md and summary.csv in the sweep directory
      _target_: torchcgmm.apps.callbacks.SweepSummary
