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


#: largest magnitude of a value read: the model trains in float32, whose squares overflow
#: above about 1.8e19
MAX_ABS_VALUE = 1e18


def _numeric(df: pd.DataFrame, columns: list[str], path: Path) -> pd.DataFrame:
    """``columns`` of ``df`` as floats; a cell that is not a number is named with its row."""
    out = {}
    for c in columns:
        col = df[c]
        values = pd.to_numeric(col, errors="coerce")
        bad = (values.isna() & col.notna()).to_numpy()
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            cell = col.iloc[i]
            hint = " (decimal commas are not read: write 1.5, not 1,5)" if "," in str(cell) else ""
            raise DataFileError(
                f"{path}: {cell!r} in column {c!r} (data row {i + 2}) is not a number{hint}"
            )
        out[c] = values.astype(float)
    return pd.DataFrame(out)


def _check_values(values: pd.DataFrame, path: Path) -> None:
    """Refuse NaN, inf and magnitudes above `MAX_ABS_VALUE`, naming the first cell."""
    a = values.to_numpy(float)
    for bad in (~np.isfinite(a), np.abs(np.nan_to_num(a)) > MAX_ABS_VALUE):
        cols = np.flatnonzero(bad.any(0))
        if len(cols):
            row, name = int(np.flatnonzero(bad[:, cols[0]])[0]), values.columns[cols[0]]
            where = f"in column {name!r} (data row {row + 2})"
            if not np.isfinite(a[row, cols[0]]):
                raise DataFileError(f"{path}: NaN or inf {where}")
            raise DataFileError(
                f"{path}: value {a[row, cols[0]]:g} {where} is too large "
                f"(|value| > {MAX_ABS_VALUE:g}; the model trains in float32)"
            )


def _read(path: Path, needed: list[str]) -> pd.DataFrame:
    """The file's rows, with every ``needed`` column present and at least one row."""
    if path.is_dir():
        raise DataFileError(f"{path}: is a directory, not a data file")
    if not path.is_file():
        raise DataFileError(f"{path}: no such data file")
    try:
        df = pd.read_csv(path)
    except Exception as err:  # parser errors, empty files, bad encodings
        raise DataFileError(f"{path}: not a readable CSV file ({err})") from err
    missing = [c for c in needed if c not in df.columns]
    if missing:
        one = len(df.columns) == 1 and ";" in str(df.columns[0])
        hint = " (the file looks ';'-separated: columns must be separated by commas)" if one else ""
        raise DataFileError(f"{path}: missing columns {missing} (has {list(df.columns)}){hint}")
    if df.empty:
        raise DataFileError(f"{path}: no data rows (only a header)")
    return df


def read_trajectories_csv(
    system: System,
    path: str | Path,
    trajectory_column: str = "trajectory",
    time_column: str = "time",
    dt_rtol: float = 1e-6,
    seed: int = 0,  # part of the generator interface; measured data ignore it
) -> TrajectoryData:
    """Load trajectories for ``system`` from ``path``; raise `DataFileError` on bad content.
    Every row is used or named in the error."""
    path = Path(path)
    states, inputs = list(system.state_names), list(system.input_names)
    df = _read(path, [trajectory_column, time_column, *states, *inputs])
    no_id = np.flatnonzero(df[trajectory_column].isna().to_numpy())
    if len(no_id):
        raise DataFileError(
            f"{path}: {len(no_id)} row(s) without a {trajectory_column!r} id "
            f"(first: data row {no_id[0] + 2})"
        )
    values = _numeric(df, [time_column, *states, *inputs], path)
    _check_values(values, path)
    values[trajectory_column] = df[trajectory_column]
    X, U, lengths = [], [], set()
    for tid, g in values.groupby(trajectory_column, sort=True):
        t = g[time_column].to_numpy(float)
        if len(t) < 2:
            raise DataFileError(
                f"{path}: trajectory {tid!r} has 1 sample; at least 2 are needed (one transition)"
            )
        steps = np.diff(t)
        if np.any(steps == 0):
            raise DataFileError(
                f"{path}: duplicated time {t[1:][steps == 0][0]} in trajectory {tid!r}"
            )
        if np.any(steps < 0):
            raise DataFileError(f"{path}: time is not increasing in trajectory {tid!r}")
        if not np.allclose(steps, system.dt, rtol=dt_rtol, atol=0):
            raise DataFileError(
                f"{path}: trajectory {tid!r} is not sampled every system.dt={system.dt} "
                f"(steps from {steps.min()} to {steps.max()})"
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
