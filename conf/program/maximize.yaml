# Maximise the steady state of one state over the system's input box.
defaults:
  - program_schema
  - _self_

objective: state
target: x3
sense: max
n_grid: 11
n_best: 3
# multistart candidates: auto = grid (n_grid^m) for m <= 2, sobol (n_sobol scrambled Sobol
# points, a power of two, seeded by the job's seed) for m >= 3; the n_best best are starts
starts: auto
n_sobol: 1024
max_spectral_radius: 1.0
stability_margin: 0.01  # mixed forms: constraint rho(A(u)) <= 1 - margin (null: off)
newton_tol: 1e-10  # implicit steady states of model.mixed=sep_xu / full
newton_maxiter: 50
# design requirements (README "Constraints, input cost, fixed inputs"); empty: none
constraints: []  # bounds on the steady state, e.g. ["x4 <= 2", "x1 >= 0.5"] (name or index)
input_cost: null  # e.g. [0.1, 0] or {u1: 0.1}: maximise J - w.u (minimise J + w.u)
fixed_inputs: null  # e.g. {u1: 5}: held there, the other inputs programmed
sweep_input:  # the programmed input-output function: {input: u1, n: 20} (or values: [...])
  input: null  # an input held at each of n values across its box, the others programmed
  n: 20
  values: null  # explicit values of that input instead of n across its box
verify:
  tol: 1e-9
  max_time: 1000.0
  true_grid: 41
  n_refine: 3
  # the true optimum's search: auto = grid (true_grid^m, L-BFGS-B refinement) for m <= 2,
  # sobol (n_sobol scrambled Sobol points drawn with verify.seed, then SLSQP with exact
  # implicit-function gradients from the n_refine best) for m >= 3; benchmarks/many_inputs.md
  design: auto
  n_sobol: 2048
  seed: 0
  n_random: 10
