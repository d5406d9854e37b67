"""The stages of one job, as plain functions over plain inputs, each returning a small dataclass:
`data.prepare_data` -> `fit.fit_model` -> `evaluate.evaluate_model` -> `program.program_model`
-> `verify.verify_u_star`. No MLflow or Hydra in here: the workflow layer (`ssprog.pipeline`,
`ssprog.recorder`) records what the stages return."""
