# EDMDc with Hermite (He_k) polynomials: degree 2 in x, 4 in u (same span as the monomials).
defaults:
  - edmdc
  - _self_

x_observables:
  - kind: hermite
    degree: 2
u_observables:
  - kind: hermite
    degree: 4
