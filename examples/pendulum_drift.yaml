# A damped pendulum whose gravity and damping coefficients drift slowly: self-triggered
# adaptive vs robust min-max MPC (Alg. 4.2). The same closed loop as
# examples/pendulum_drift.py.
#
#   ampc run --config examples/pendulum_drift.yaml [--quick] [--out DIR]
#
# phi'' = -a sin(phi) - b phi' + u, v = (a, b) unknown and drifting, forward Euler with
# dt = 0.1, x = (phi, phi'):  x+ = f(x, u) + g(x) v + d (eq. (2.13)) with
#   f = A x + B u = (phi + dt phi', phi' + dt u),  g = [[0, 0], [-dt sin(phi), -dt phi']].
# Nonlinear terms are data, never code: {coef: c, fn: sin, state: i} is c * sin(x_i).
name: pendulum-drift
title: Pendulum with drifting gravity and damping coefficients
system:
  kind: affine_nonlinear
  dt: 0.1
  A: [[1.0, 0.1], [0.0, 1.0]]
  B: [[0.0], [0.1]]
  g:                                        # n_x rows of n_v entries, each a list of terms
    - [[], []]
    - [[{coef: -0.1, fn: sin, state: 0}], [{coef: -0.1, fn: identity, state: 1}]]
constraints:
  state: {type: box, lower: [-1.0, -2.0], upper: [1.0, 2.0]}
  input: {type: box, lower: [-2.0], upper: [2.0]}
uncertainty:
  parameter_set: {type: box, lower: [0.5, 0.0], upper: [2.0, 0.6]}   # V
  drift: {rate: 0.005}                      # |v+ - v| <= 0.005; start uniform in V
  disturbance: {type: box, lower: [-0.002, -0.002], upper: [0.002, 0.002]}   # D
initial_state: [0.9, -0.6]
cost:
  Q: [[1.0, 0.0], [0.0, 1.0]]
  R: [[0.1]]
horizon: 5
controllers:
  - type: self_triggered_minmax
    label: ST-AMPC (adaptive)
    adaptive: true
    H_max: 4
    estimator: {type: zonotopic}
    terminal:                               # Assumption 2.1, checked before the run
      P: [[51.52942586683814, 20.839116277151955], [20.839116277151955, 19.567257715262524]]
      K: [[-0.0059510922979913615, -2.00115619855996]]
      S: [[1.0398472259173386, 0.2035559341040033], [0.2035559341040033, 1.0398472248060666]]
      level: 1.0
  - type: self_triggered_minmax
    label: ST-RMPC (robust)
    adaptive: false
    H_max: 4
    terminal:
      P: [[51.52942586683814, 20.839116277151955], [20.839116277151955, 19.567257715262524]]
      K: [[-0.0059510922979913615, -2.00115619855996]]
      S: [[1.0398472259173386, 0.2035559341040033], [0.2035559341040033, 1.0398472248060666]]
      level: 1.0
simulation:
  steps: 40
  quick_steps: 4
  seed: 0
campaign:
  runs: 3
  seed: 0
