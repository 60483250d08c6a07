# The Sawyer of Table 8.1 and the null-space IK of Alg. 6 (Eqs. 7.15-7.20).
# ik: NullSpaceIK's own defaults, every one written out so that a run's config shows them
# (tests/test_recipes.py checks that they stay equal to the constructor's).
defaults:
  - robot_schema     # torchcgmm/apps/configs.py: keys and types checked at composition
  - _self_
ik:
  _target_: torchcgmm.robot.NullSpaceIK
  step_size: 1.0          # alpha of Eq. 7.20
  damping: 0.001          # lambda of J_E^+
  null_damping: 0.05      # lambda of [J_W (I - J_E^+ J_E)]^+ (rank <= 1: must be > 0)
  max_step: 0.3           # rad per iteration
  tol: 1.0e-7             # epsilon on ||delta phi||
  max_iter: 100
  position_tolerance: 1.0e-4
  orientation_tolerance: 1.0e-3
  null_space: true
  joint_limits: true
  coarse_stride: 10       # every 10th step solved in order, the rest in parallel
  restarts: 16            # further IK tracks where the first one misses or jumps; the path is chosen across all
  limit_margin: 0.05      # rad kept from every joint limit
  jump_threshold: 0.2     # rad between consecutive steps counts as a jump (warned, in metrics.json)
  random_state: 0         # seeds the restarts' random starting configurations
# The real robot's frame the hand targets refer to, in the DH flange frame: (xyz m, rpy rad).
# Default: Rethink's right_hand (80 deg about the flange axis, 0.75 mm along it); [[0,0,0],[0,0,0]]: the DH flange.
tool_frame: [[0.0, 0.0, 0.00075], [0.0, 0.0, 1.396266]]
# What the exported trajectories must respect (robot convention, right_j0..right_j6).
limits:
  _target_: torchcgmm.robot.JointLimits
  # Rethink's sawyer_description/urdf/sawyer_base.urdf.xacro
  lower: [-3.0503, -3.8095, -3.0426, -3.0439, -2.9761, -2.9761, -4.7124]
  upper: [3.0503, 2.2736, 3.0426, 3.0439, 2.9761, 2.9761, 4.7124]
  velocity: [1.74, 1.328, 1.957, 1.957, 3.485, 3.485, 4.545]
  # Rethink's sawyer_moveit_config/config/joint_limits.yaml plans with 2.0 rad/s^2 on every joint
  acceleration: 2.0
  max_step: 0.2           # rad between consecutive exported points
export:
  sample_rate: 100.0      # points per second (TOPP-RA retiming, toppra)
  approach_from_neutral: true   # prepend a move from Intera's neutral pose to the first point
  keep_pace: true         # never faster than demonstrated
  path_tolerance: 5.0e-5  # m: IK points are added where the joint spline between them leaves the reference
retargeting:
  _target_: torchcgmm.robot.Retargeting
  scale: 1.4              # lambda of Eqs. 6.1, 6.3
  offset: [0.0, 0.0, 0.0] # human shoulder in the robot's base frame (joint 2's height)
