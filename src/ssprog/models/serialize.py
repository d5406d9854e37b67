"""Save / load fitted estimators without pickled code (torch ``weights_only=True``)."""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ssprog.data.trajectories import Standardizer
from ssprog.models.koopman import KoopmanModel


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


def load_estimator(path: str | Path) -> tuple[nn.Module, Standardizer, Standardizer]:
    """Rebuild the estimator saved by `save_model` (only classes inside ``ssprog``)."""
    try:
        blob = torch.load(path, weights_only=True, map_location="cpu")
        module, _, name = blob["class"].rpartition(".")
    except Exception as err:
        raise ValueError(
            f"{path}: not a readable ssprog model file ({describe_load_error(err)})"
        ) from err
    if not module.startswith("ssprog."):
        raise ValueError(f"{path}: refusing to load class {blob['class']!r} outside ssprog")
    est = getattr(importlib.import_module(module), name)(**blob["init"])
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
