# The Sawyer of Table 8.1 and the null-space IK of Alg. 6 (Eqs. 7.15-7.20).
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
retargeting:
  _target_: torchcgmm.robot.Retargeting
  scale: 1.4              # lambda of Eqs. 6.1, 6.3
  offset: [0.0, 0.0, 0.0] # human shoulder in the robot's base frame (joint 2's height)
