# Mass-spring-damper with uncertain stiffness and damping and an additive disturbance:
# adaptive elastic tube MPC (Alg. 3.1) against the robust elastic and the homothetic
# tube MPC. The same closed loop as examples/mass_spring_damper.py.
#
#   ampc run --config examples/mass_spring_damper.yaml [--quick] [--out DIR]
#
# m q'' + c q' + k q = u with k = k0 + dk, c = c0 + dc, theta = (dk, dc), forward Euler
# with dt = 0.2, m = 1, k0 = 1, c0 = 0.4: x = (q, q'),
#   x+ = (A0 + dk A_1 + dc A_2) x + B0 u + w.
name: mass-spring-damper
title: Mass-spring-damper, uncertain stiffness and damping
system:
  kind: linear_parametric
  dt: 0.2
  A0: [[1.0, 0.2], [-0.2, 0.92]]          # [[1, dt], [-dt k0/m, 1 - dt c0/m]]
  B0: [[0.0], [0.2]]                      # [[0], [dt/m]]
  A:                                      # one matrix per parameter
    - [[0.0, 0.0], [-0.2, 0.0]]           # dk
    - [[0.0, 0.0], [0.0, -0.2]]           # dc
  B:
    - [[0.0], [0.0]]
    - [[0.0], [0.0]]
constraints:
  state: {type: box, lower: [-2.0, -2.0], upper: [2.0, 2.0]}   # |q| <= 2, |q'| <= 2
  input: {type: box, lower: [-1.5], upper: [1.5]}              # |u| <= 1.5
uncertainty:
  parameter_set: {type: box, lower: [-0.5, -0.3], upper: [0.5, 0.3]}   # Theta_0
  true_parameter: [0.4, -0.25]            # the plant is stiffer and less damped
  disturbance: {type: box, lower: [-0.005, -0.005], upper: [0.005, 0.005]}   # W
initial_state: [0.5, 0.0]
cost:
  Q: [[1.0, 0.0], [0.0, 1.0]]
  R: [[0.1]]
horizon: 10
controllers:
  - {type: adaptive_elastic_tube, label: "adaptive (Alg. 3.1)",
     estimator: {type: polytopic, directions: parameter_set}}
  - {type: elastic_tube, label: "elastic (robust)"}
  - {type: homothetic_tube, label: "homothetic (adaptive)",
     estimator: {type: polytopic, directions: parameter_set}}
simulation:
  steps: 40
  quick_steps: 6                          # --quick
  seed: 0
campaign:                                 # ampc campaign --config ...
  runs: 4                                 # seeds 0..3 at every sweep point
  seed: 0
  workers: 2
  sweep:                                  # every combination of these values
    uncertainty.true_parameter: [[0.4, -0.25], [-0.3, 0.2]]
