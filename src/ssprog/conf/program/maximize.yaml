# Maximise the steady state of one state over the system's input box.
defaults:
  - program_schema
  - _self_

objective: state
target: x3
sense: max
n_grid: 11
n_best: 3
max_spectral_radius: 1.0
stability_margin: 0.01  # mixed forms: constraint rho(A(u)) <= 1 - margin (null: off)
newton_tol: 1e-10  # implicit steady states of model.mixed=sep_xu / full
newton_maxiter: 50
verify:
  tol: 1e-9
  max_time: 1000.0
  true_grid: 41
  n_refine: 3
  n_random: 10
