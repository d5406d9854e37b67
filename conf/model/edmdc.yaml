# EDMD with control: state-inclusive monomials of degree 2 in x and 4 in u, constant in psi_u.
defaults:
  - edmdc_schema
  - _self_

_target_: ssprog.models.edmdc.EDMDc
n_states: ???
n_inputs: ???
x_observables:
  - kind: monomials
    degree: 2
u_observables:
  - kind: monomials
    degree: 4
input_constant: true
mixed: none
alpha: 0.0
rank: null
