# A differential-drive robot on a closed path through your own waypoints: adaptive
# learning MPC (Alg. 6.1) against its robust counterpart. The same closed loop as
# examples/unicycle_waypoints.py.
#
#   ampc run --config examples/unicycle_waypoints.yaml [--quick] [--out DIR]
#
# The path is the trigonometric interpolant through the waypoints (one lap per period);
# the head-point distance r* is unknown in R_0 (the parameter set); the ALMPC learns it
# with the dead-zone RLS (6.11), the RMPC keeps the centre of R_0.
name: unicycle-waypoints
title: Unicycle on a closed path through user waypoints
system:
  kind: unicycle
  waypoints: [[1.0, 0.0], [0.6, 0.7], [-0.2, 0.6], [-0.9, 0.1], [-0.5, -0.6], [0.4, -0.7]]
  period: 60.0                              # seconds per lap
  start_offset: [-0.1, 0.1, 0.0]            # start = reference at t = 0 + offset
uncertainty:
  parameter_set: {type: box, lower: [0.45], upper: [0.95]}   # R_0
  true_parameter: [0.55]                    # r*, unknown to the controllers
  disturbance: {type: disc, radius: 0.004}  # |d| <= 0.004 on the position
controllers:
  - {type: almpc, label: ALMPC, solver: sqp, estimator: {type: deadzone_rls}}
  - {type: rmpc, label: RMPC, solver: sqp}
simulation:
  steps: 600                                # one lap at dt = 0.1
  quick_steps: 8
  seed: 0
campaign:
  runs: 3
  seed: 0
  sample_true_parameter: true               # r* uniform in R_0 in every run
