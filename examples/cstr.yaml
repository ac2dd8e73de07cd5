# A continuous stirred tank reactor with an uncertain heat of reaction: the self-triggered
# adaptive min-max MPC (Alg. 4.2) against the periodic robust one (P0). The same closed
# loop as examples/cstr.py.
#
#   ampc run --config examples/cstr.yaml [--quick] [--out DIR]
#
# Dimensionless deviations from the operating point: concentration c, temperature T,
# coolant input u; the reaction rate's deviation r(c, T) = ks ((1 + c) e^{gamma T/(1 + T)} - 1)
# consumes the reactant and heats the tank by theta r, theta unknown in [0.5, 1.5]:
#   c' = -c/tau - r(c, T),   T' = -T/tau - kappa T + theta r(c, T) + u.
# Sampled with dt = 0.1 by forward Euler (one substep keeps it affine in theta, (2.13)).
name: cstr
title: CSTR with an uncertain heat of reaction
system:
  kind: nonlinear
  states: [c, T]
  inputs: [u]
  parameters: [theta]
  constants: {tau: 1.0, ks: 0.5, gamma: 2.0, kappa: 1.0}
  units: {c: "-", T: "-", u: "-", time: "-"}
  time: continuous
  dt: 0.1
  discretisation: {method: euler, substeps: 1}
  dynamics:
    - "-c/tau - ks*((1 + c)*exp(gamma*T/(1 + T)) - 1)"
    - "-T/tau - kappa*T + theta*ks*((1 + c)*exp(gamma*T/(1 + T)) - 1) + u"
  outputs: {temperature: "T"}
constraints:
  state: {type: box, lower: [-0.5, -0.5], upper: [0.5, 0.5]}
  input: {type: box, lower: [-1.0], upper: [1.0]}
uncertainty:
  parameter_set: {type: box, lower: [0.5], upper: [1.5]}
  true_parameter: [1.2]
  disturbance: {type: box, lower: [-0.001, -0.001], upper: [0.001, 0.001]}
initial_state: [0.3, -0.2]
cost:
  Q: [[1.0, 0.0], [0.0, 1.0]]
  R: [[0.1]]
horizon: 5
controllers:
  - type: self_triggered_minmax
    label: ST-AMPC (adaptive)
    adaptive: true
    H_max: 4
    terminal:                               # Assumption 2.1, checked before the run
      P: [[10.907190975712656, -1.4156524367715406], [-1.4156524367715406, 14.204884778670689]]
      K: [[0.9755486609736324, -5.0649035973471035]]
      S: [[27.071498764418607, 1.7662076591754126e-05], [1.7662076591754126e-05, 27.071498764430565]]
      level: 1.0
  - type: self_triggered_minmax
    label: P0 (periodic robust)
    adaptive: false
    H_max: 1
    terminal:
      P: [[10.907190975712656, -1.4156524367715406], [-1.4156524367715406, 14.204884778670689]]
      K: [[0.9755486609736324, -5.0649035973471035]]
      S: [[27.071498764418607, 1.7662076591754126e-05], [1.7662076591754126e-05, 27.071498764430565]]
      level: 1.0
simulation:
  steps: 30
  quick_steps: 3
  seed: 0
