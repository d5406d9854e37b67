# Additive deepDMD with control (K_xu = 0); n_states / n_inputs come from the system.
defaults:
  - deepdmd_schema
  - _self_

_target_: ssprog.models.deepdmd.DeepKoopman
n_states: ???
n_inputs: ???
n_lift_x: 20
n_lift_u: 10
width: 64
depth: 2
activation: elu
input_constant: true
mixed: none  # none | sep_ux | sep_xu | full (see experiments/mixed_terms)
mixed_inputs: ${.n_inputs}  # separable forms: products with u itself (null: all of psi_u)
stability_weight: null  # null: 10 for sep_ux (rho(A(u)) penalty), 0 otherwise
stability_penalty: squared  # squared | linear (exact: holds the radius once the weight is large)
conserve: false  # true: every lifted step keeps the system's conserved totals exactly
rest_weight: 0.0  # > 0: also fit the model's steady state to trajectories that end at rest
rest_tol: 1e-6  # at rest: last-step change |x_T - x_T-1| / |x_T| below this
horizon: 20
multistep_weight: 1.0
lambda1: 0.0
lambda2: 0.0
# fixed EDMD dictionaries next to the networks' features (ssprog.models.dictionaries specs):
# psi_x = [z; x_observables(z); phi_x(z)], psi_u = [v; u_observables(v); phi_u(v); 1]
x_observables: []  # e.g. [{kind: hill, K: [0.1, 1.0, 10.0]}] (physical units)
u_observables: []  # e.g. [{kind: monomials, degree: 3}]
