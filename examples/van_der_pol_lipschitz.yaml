# The Van der Pol oscillator of examples/van_der_pol.yaml under the Lipschitz-tightened
# robust NMPC (Algorithm 5.1 of Ch. 5), from the configuration file alone.
#
#   ampc run --config examples/van_der_pol_lipschitz.yaml [--quick] [--out DIR]
#
# x1' = x2,  x2' = -x1 + mu (1 - x1^2) x2 + u + theta x1. The controller predicts with
# theta at the centre of the parameter box and integrates xdot by RK4; the plant integrates
# the true model. The terminal ingredients come from Remark 5.1 (kappa), the Lipschitz
# constant L and the model-error bound omega_bar are sampled over the constraint box and
# the parameter box (estimates; give L and omega_bar for a guarantee), and the conditions
# (5.12a)-(5.12c) are checked and recorded (details.json, audit assumptions_hold). They
# hold here for a small parameter box and a short horizon: the tightening (5.10) grows as
# omega_bar e^{L t}.
name: van-der-pol-lipschitz
title: Van der Pol oscillator under the Lipschitz robust NMPC
system:
  kind: nonlinear
  states: [x1, x2]
  inputs: [u]
  parameters: [theta]
  constants: {mu: 0.5}
  units: {x1: m, x2: m/s, u: N, time: s}
  time: continuous
  dt: 0.1
  discretisation: {method: rk4, substeps: 1}
  dynamics:
    - "x2"
    - "-x1 + mu*(1 - x1**2)*x2 + u + theta*x1"
  outputs: {position: "x1"}
constraints:
  state: {type: box, lower: [-2.0, -2.0], upper: [2.0, 2.0]}
  input: {type: box, lower: [-2.0], upper: [2.0]}
uncertainty:
  parameter_set: {type: box, lower: [-0.0002], upper: [0.0002]}
  true_parameter: [0.0001]
initial_state: [0.5, 0.0]
cost:
  Q: [[10.0, 0.0], [0.0, 10.0]]
  R: [[1.0]]
horizon: 2
controllers:
  - type: lipschitz_nmpc
    label: RNMPC
    kappa: 0.8
simulation:
  steps: 30
  quick_steps: 3
  seed: 0
