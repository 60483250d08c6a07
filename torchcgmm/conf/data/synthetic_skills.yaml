# The ten synthetic arm skills (docs/concepts.md, "Data that ship offline"), generated as Vive sessions and read through perception.
defaults:
  - synthetic_skills_schema     # torchcgmm/apps/configs.py: keys and types checked at composition
  - _self_
kind: synthetic_skills
skills: [BO, CU, CI, PP, PI, SA, SC, TE, TH, WA]
n_demos: 10        # per skill: the first n_batch are labelled, the rest arrive one by one
n_batch: 6
time_step: 0.016666666666666666   # 60 Hz
directory: null
names: null
