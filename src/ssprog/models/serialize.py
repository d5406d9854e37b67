"""Save / load fitted estimators without pickled code (torch ``weights_only=True``)."""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ssprog.data.trajectories import Standardizer
from ssprog.models import deepdmd, dmdc, edmdc  # noqa: F401  (they register their classes)
from ssprog.models.contract import ESTIMATORS
from ssprog.models.koopman import KoopmanModel

_PLAIN = (str, int, float, bool, type(None))


def save_model(
    estimator: nn.Module,
    x_scaler: Standardizer,
    u_scaler: Standardizer,
    path: str | Path,
    init_kwargs: dict,
    state_names: list[str] | tuple = (),
    input_names: list[str] | tuple = (),
) -> None:
    """Write the estimator's class, constructor arguments, tensors and scalers to ``path``."""
    cls = type(estimator)
    torch.save(
        {
            "class": f"{cls.__module__}.{cls.__qualname__}",
            "init": dict(init_kwargs),
            "state_names": list(state_names),
            "input_names": list(input_names),
            "state": estimator.state_dict(),
            "x_scaler": x_scaler.to_dict(),
            "u_scaler": u_scaler.to_dict(),
        },
        path,
    )


def describe_load_error(err: BaseException) -> str:
    """One line for a failed ``torch.load``; names what the weights-only loader refused."""
    text = " ".join(str(err).split())
    if "WeightsUnpickler error:" in text:
        detail = text.split("WeightsUnpickler error:", 1)[1]
        detail = detail.split(" Please use")[0].split(" Check the documentation")[0]
        return f"refused by torch's weights-only loader: {detail.strip().rstrip('.')}"
    return f"{type(err).__name__}: {text[:300]}"


def _plain(value: Any, where: str) -> None:
    """Constructor arguments from a file: plain numbers, strings, lists and mappings only, and
    no ``_target_`` anywhere (nothing that a config instantiator could turn into code)."""
    if isinstance(value, Mapping):
        for k, v in value.items():
            if not isinstance(k, str) or k.startswith("_"):
                raise ValueError(f"{where}: key {k!r} is not a constructor argument")
            _plain(v, f"{where}.{k}")
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _plain(v, f"{where}[{i}]")
    elif not isinstance(value, _PLAIN):
        raise ValueError(f"{where}: {type(value).__name__} is not a plain value")


def _checked_class(path: str | Path, blob: Mapping[str, Any]) -> type[nn.Module]:
    """The registered estimator class a model file names, with its arguments checked against
    that class's signature."""
    name, init = blob.get("class"), blob.get("init")
    cls = ESTIMATORS.get(name) if isinstance(name, str) else None
    if cls is None:
        known = ", ".join(sorted(ESTIMATORS))
        raise ValueError(f"{path}: refusing to load class {name!r} (known: {known})")
    if not isinstance(init, Mapping):
        raise ValueError(f"{path}: its constructor arguments are not a mapping")
    params = inspect.signature(cls).parameters
    unknown = sorted(k for k in init if k not in params)
    if unknown:
        raise ValueError(f"{path}: {name} takes no argument(s) {unknown}")
    try:
        _plain(dict(init), "init")
    except ValueError as err:
        raise ValueError(f"{path}: refusing its constructor arguments: {err}") from err
    return cls


def load_estimator(path: str | Path) -> tuple[nn.Module, Standardizer, Standardizer]:
    """Rebuild the estimator saved by `save_model`: only the registered estimator classes
    (`ESTIMATORS`) with plain constructor arguments; never code named by the file."""
    try:
        blob = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as err:
        raise ValueError(
            f"{path}: not a readable ssprog model file ({describe_load_error(err)})"
        ) from err
    if not isinstance(blob, Mapping):
        raise ValueError(f"{path}: not an ssprog model file (no class and arguments)")
    est = _checked_class(path, blob)(**blob["init"])
    try:
        est.load_state_dict(blob["state"])
    except RuntimeError as err:
        raise ValueError(
            f"{path}: model file does not match {blob['class']}: {str(err).splitlines()[0]}"
        ) from err
    scalers = [
        Standardizer(np.asarray(blob[k]["mean"]), np.asarray(blob[k]["std"]))
        for k in ("x_scaler", "u_scaler")
    ]
    return est, *scalers


def load_model(path: str | Path) -> KoopmanModel:
    """The `KoopmanModel` of a saved estimator."""
    est, xs, us = load_estimator(path)
    return est.to_koopman(xs, us)
