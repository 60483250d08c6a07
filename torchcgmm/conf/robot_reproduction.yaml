# Thesis Ch. 8.4: skill reproduction on the Sawyer (Figs. 8.12-8.13, Table 8.2) and the IK benchmark.
#   python recipes/robot_reproduction.py
defaults:
  - robot_reproduction_schema     # torchcgmm/apps/configs.py
  - _self_
  - robot: sawyer
  - model@methods.CGMM-CGMR.mixture: cgmm
  - regression@methods.CGMM-CGMR.regressor: cgmr
  - model@methods.GMM-GMR.mixture: gmm
  - regression@methods.GMM-GMR.regressor: gmr

# Fitted in the states' own units, as the main job's learner fits them: the columns of arm states
# differ in spread by up to 500x (time 0.75 s; hand x and quaternion components 0.001-0.002 on the
# saw), and per-column standardisation turns those near-constant columns into unit-variance noise
# (the saw's reference is then 114 mm off its demos at any K, for CGMR and GMR alike).
methods:
  CGMM-CGMR:
    regressor:
      standardize: false
  GMM-GMR:
    regressor:
      standardize: false
n_components: 6
n_demos: 10
skills: [BO, CU, CI, PP, PI, SA, SC, TE, TH, WA]
convergence_states: 3     # Fig. 8.12: single states solved from the neutral pose
convergence_step_size: 0.2
benchmark:
  run: true
  n_trajectories: 10
  n_steps: 200
  with_pytorch_kinematics: true
random_state: 0
docs_dir: docs
