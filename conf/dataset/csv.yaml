# Measured trajectories from a CSV file in long form: columns `trajectory`, `time`, one per
# state and one per input, named as the system names them (inputs read as zero-order hold).
# Every trajectory: same number of samples, spaced by system.dt.
#   ssprog dataset=csv dataset.generator.path=/abs/path/data.csv dataset.n_val=5 dataset.n_test=20
defaults:
  - csv_schema
  - _self_

generator:
  _target_: ssprog.data.measured.read_trajectories_csv
  path: ???
  trajectory_column: trajectory
  time_column: time
  dt_rtol: 1e-6
n_val: 10
n_test: 50
batch_size: 128
