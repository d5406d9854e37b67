"""Measured (or exported) time series from a CSV file in long form.

One row per sample: a trajectory id column, a time column, one column per state and one per
input (named as the system names them). Inputs are read as zero-order hold: the input recorded
at sample k acts over the interval [t_k, t_k+1). Every trajectory must have the same number of
samples on a uniform grid with the system's step ``dt``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ssprog.data.trajectories import TrajectoryData
from ssprog.systems.base import System


class DataFileError(ValueError):
    """A data file that cannot be used; the message names the file and the problem."""


def read_trajectories_csv(
    system: System,
    path: str | Path,
    trajectory_column: str = "trajectory",
    time_column: str = "time",
    dt_rtol: float = 1e-6,
    seed: int = 0,  # part of the generator interface; measured data ignore it
) -> TrajectoryData:
    """Load trajectories for ``system`` from ``path``; raise `DataFileError` on bad content."""
    path = Path(path)
    if not path.is_file():
        raise DataFileError(f"{path}: no such data file")
    try:
        df = pd.read_csv(path)
    except Exception as err:  # parser errors, empty files, bad encodings
        raise DataFileError(f"{path}: not a readable CSV file ({err})") from err
    states, inputs = list(system.state_names), list(system.input_names)
    needed = [trajectory_column, time_column, *states, *inputs]
    missing = [c for c in needed if c not in df.columns]
    if missing:
        raise DataFileError(f"{path}: missing columns {missing} (has {list(df.columns)})")
    values = df[[time_column, *states, *inputs]]
    bad = values.columns[values.isna().any() | ~np.isfinite(values.to_numpy(float)).all(0)]
    if len(bad):
        row = int(np.flatnonzero(values[bad[0]].isna() | ~np.isfinite(values[bad[0]]))[0])
        raise DataFileError(f"{path}: NaN or inf in column {bad[0]!r} (data row {row + 2})")
    X, U, lengths = [], [], set()
    for tid, g in df.groupby(trajectory_column, sort=True):
        t = g[time_column].to_numpy(float)
        steps = np.diff(t)
        if np.any(steps == 0):
            raise DataFileError(
                f"{path}: duplicated time {t[1:][steps == 0][0]} in trajectory {tid!r}"
            )
        if np.any(steps < 0):
            raise DataFileError(f"{path}: time is not increasing in trajectory {tid!r}")
        if len(t) < 2 or not np.allclose(steps, system.dt, rtol=dt_rtol, atol=0):
            raise DataFileError(
                f"{path}: trajectory {tid!r} is not sampled every system.dt={system.dt} "
                f"(steps from {steps.min() if len(steps) else 'n/a'} to "
                f"{steps.max() if len(steps) else 'n/a'})"
            )
        X.append(g[states].to_numpy(float))
        U.append(g[inputs].to_numpy(float)[:-1])
        lengths.add(len(t))
    if len(lengths) != 1:
        raise DataFileError(f"{path}: trajectories differ in length ({sorted(lengths)} samples)")
    return TrajectoryData(
        np.stack(X), np.stack(U), system.dt, system.state_names, system.input_names
    )


def write_trajectories_csv(data: TrajectoryData, path: str | Path) -> None:
    """Write ``data`` in the long format `read_trajectories_csv` reads (last input repeated)."""
    n, t1, _ = data.X.shape
    u = np.concatenate([data.U, data.U[:, -1:]], axis=1)
    df = pd.DataFrame(data.X.reshape(n * t1, -1), columns=list(data.state_names))
    df[list(data.input_names)] = u.reshape(n * t1, -1)
    df.insert(0, "time", np.tile(np.arange(t1) * data.dt, n))
    df.insert(0, "trajectory", np.repeat(np.arange(n), t1))
    df.to_csv(path, index=False)
