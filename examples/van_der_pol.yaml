# A Van der Pol oscillator with an uncertain stiffness, written as engineers write it:
# named states, inputs and parameters with units, continuous-time expressions. The
# self-triggered adaptive min-max MPC (Alg. 4.2) against the periodic robust one (P0).
# The same closed loop as examples/van_der_pol.py.
#
#   ampc run --config examples/van_der_pol.yaml [--quick] [--out DIR]
#
# x1' = x2,  x2' = -x1 + mu (1 - x1^2) x2 + u + theta x1,  theta unknown in [-0.2, 0.2].
# The expressions are parsed by an allow-list into CasADi (nothing is evaluated) and
# sampled with dt = 0.1 by forward Euler (one substep keeps the model affine in theta,
# the form (2.13)).
name: van-der-pol
title: Van der Pol oscillator with an uncertain stiffness
system:
  kind: nonlinear
  states: [x1, x2]
  inputs: [u]
  parameters: [theta]
  constants: {mu: 0.5}
  units: {x1: m, x2: m/s, u: N, time: s}
  time: continuous
  dt: 0.1
  discretisation: {method: euler, substeps: 1}
  dynamics:
    - "x2"
    - "-x1 + mu*(1 - x1**2)*x2 + u + theta*x1"
  outputs: {position: "x1"}
constraints:
  state: {type: box, lower: [-2.0, -2.0], upper: [2.0, 2.0]}
  input: {type: box, lower: [-2.0], upper: [2.0]}
uncertainty:
  parameter_set: {type: box, lower: [-0.2], upper: [0.2]}
  true_parameter: [0.1]
initial_state: [0.5, 0.0]
horizon: 4
controllers:
  - type: self_triggered_minmax
    label: ST-AMPC (adaptive)
    adaptive: true
    H_max: 3
    terminal:                               # Assumption 2.1, checked before the run
      P: [[6371.021994203944, 1788.95240544947], [1788.95240544947, 2473.7611693952263]]
      K: [[-1.3316883507208315, -1.9560921668194038]]
      S: [[2.4561721140406254, 0.6870851105762837], [0.6870851105762837, 0.957212976219022]]
      level: 1.0
  - type: self_triggered_minmax
    label: P0 (periodic robust)
    adaptive: false
    H_max: 1
    terminal:
      P: [[6371.021994203944, 1788.95240544947], [1788.95240544947, 2473.7611693952263]]
      K: [[-1.3316883507208315, -1.9560921668194038]]
      S: [[2.4561721140406254, 0.6870851105762837], [0.6870851105762837, 0.957212976219022]]
      level: 1.0
simulation:
  steps: 30
  quick_steps: 3
  seed: 0
