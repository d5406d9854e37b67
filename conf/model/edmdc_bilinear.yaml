# Bilinear EDMDc (the sep_ux mixed form): psi_x = x, psi_u = [u; degree-2 monomials; 1] and
# the products psi_u_j * psi_x_i, so the steady state solves (I - Kx - Kxu M_u(u)) psi = Ku psi_u.
defaults:
  - edmdc
  - _self_

x_observables:
  - kind: identity
u_observables:
  - kind: monomials
    degree: 2
mixed: sep_ux
