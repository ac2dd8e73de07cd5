# A small valid configuration shared by the configuration tests: a double integrator
# with one uncertain entry and a nominal MPC (fast to build and to run).
name: toy
system:
  kind: linear_parametric
  A0: [[1.0, 0.1], [0.0, 1.0]]
  B0: [[0.0], [0.1]]
  A: [[[0.0, 0.0], [0.1, 0.0]]]
constraints:
  state: {type: box, lower: [-5, -5], upper: [5, 5]}
  input: {type: box, lower: [-2], upper: [2]}
uncertainty:
  parameter_set: {type: box, lower: [-1], upper: [1]}
  true_parameter: [0.5]
initial_state: [1.0, 0.0]
controllers:
  - {type: nominal, label: MPC}
simulation: {steps: 10, quick_steps: 3}
