"""Whether this machine can run a config: memory for its data and grids, the trainer's
accelerator, devices and time limit."""

from __future__ import annotations

import os
import re
from typing import Any

import torch
from omegaconf import DictConfig, ListConfig

from ssprog.config.errors import require as _require
from ssprog.programming.sampling import DESIGNS, resolve_design
from ssprog.systems.base import System


def _size(n_bytes: float) -> str:
    """A byte count for people: 3 digits, binary units."""
    for unit in ("bytes", "KiB", "MiB", "GiB"):
        if n_bytes < 1024:
            return f"{n_bytes:.3g} {unit}"
        n_bytes /= 1024
    return f"{n_bytes:.3g} TiB"


def available_memory() -> int | None:
    """Bytes of memory available to a job now: psutil's estimate where it is installed, else
    the kernel's MemAvailable, else the physical memory (os.sysconf); None if unknown."""
    try:
        import psutil  # optional

        return int(psutil.virtual_memory().available)
    except ImportError:
        pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(cfg: DictConfig, system: System) -> None:
    """Refuse generated data or input grids whose arrays alone (8-byte floats, a lower bound
    of what the job holds) exceed the memory available."""
    limit = available_memory()
    if limit is None:
        return
    gen, width = cfg.dataset.generator, system.n_states + system.n_inputs
    more = f"more than the {_size(limit)} of memory available"
    if "n_trajectories" in gen and "n_steps" in gen:
        n = gen.n_trajectories + gen.get("n_unforced", 0)
        need = n * gen.n_steps * width * 8
        _require(
            need <= limit,
            "dataset.generator",
            f"{n} trajectories x {gen.n_steps} samples x {width} states and inputs x 8 bytes "
            f"= {_size(need)}, {more}",
        )
    m, p = system.n_inputs, cfg.program
    for key, n, design, n_sobol in (
        ("program.verify.true_grid", p.verify.true_grid, p.verify.design, p.verify.n_sobol),
        ("program.n_grid", p.n_grid, p.starts, p.n_sobol),
    ):
        if design in DESIGNS and resolve_design(design, m) == "sobol":  # instead of the grid
            need, what = n_sobol * width * 8, f"{n_sobol} Sobol points"
            key = key.rsplit(".", 1)[0] + ".n_sobol"
        else:
            need, what = n**m * width * 8, f"{n}^{m} = {n**m} grid points"
        _require(
            need <= limit,
            key,
            f"{what} x {width} states and inputs x 8 bytes = {_size(need)}, {more}",
        )


#: ``trainer.max_time``, as Lightning reads it
_DURATION = re.compile(r"(\d+):(\d\d):(\d\d):(\d\d)")


def _devices(devices: Any) -> str | int | list[int]:
    """``trainer.devices`` as Lightning reads it: ``auto``, a count (-1: all) or indices."""
    value = devices
    if isinstance(value, str) and value != "auto":
        parts = [p.strip() for p in value.strip().rstrip(",").split(",")]
        if all(re.fullmatch(r"-?\d+", p) for p in parts):
            value = int(parts[0]) if len(parts) == 1 else [int(p) for p in parts]
    if isinstance(value, ListConfig):
        value = list(value)
    ok = value == "auto"
    if isinstance(value, int) and not isinstance(value, bool):
        ok = value == -1 or value >= 1
    elif isinstance(value, list):
        ok = len(value) > 0 and all(
            isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in value
        )
    _require(
        ok,
        "trainer.devices",
        f"must be a count >= 1, -1 (all), 'auto' or a list of device indices, got {devices!r}",
    )
    return value


def _accelerator_present() -> bool:
    """Whether torch sees a CUDA or an Apple MPS device."""
    return torch.cuda.is_available() or torch.backends.mps.is_available()


def _cpu_devices(devices: Any) -> None:
    """On the CPU, ``trainer.devices`` counts processes."""
    _require(
        devices == "auto" or (isinstance(devices, int) and devices >= 1),
        "trainer.devices",
        f"on the CPU, must be a count of processes >= 1 or auto, got {devices!r}",
    )


def check_trainer(trainer: DictConfig) -> None:
    """The Lightning settings this machine can honour: ``max_time`` as DD:HH:MM:SS, an
    accelerator that exists here, as many devices as it has (the CPU: a count of processes).
    Lightning is imported only for an accelerator other than the CPU (a plain-loop job on a
    CPU machine never imports it)."""
    max_time = trainer.get("max_time")
    if max_time is not None:
        match = _DURATION.fullmatch(str(max_time).strip())
        _require(
            match is not None,
            "trainer.max_time",
            f"must be DD:HH:MM:SS (e.g. 00:12:00:00) or null, got {max_time!r}",
        )
        _require(
            any(int(g) for g in match.groups()),
            "trainer.max_time",
            f"must be longer than 0, got {max_time!r}",
        )
    devices = _devices(trainer.get("devices", "auto"))
    name = trainer.get("accelerator", "auto")
    if name == "cpu" or (name == "auto" and not _accelerator_present()):
        _cpu_devices(devices)
        return
    from lightning.pytorch.accelerators import AcceleratorRegistry

    known = sorted(AcceleratorRegistry.available_accelerators())
    _require(
        name in ("auto", "gpu", *known),
        "trainer.accelerator",
        f"unknown {name!r} (known: auto, gpu, {', '.join(known)})",
    )
    kinds = {"auto": [k for k in known if k != "cpu"], "gpu": ["cuda", "mps"]}.get(name, [name])
    found = [AcceleratorRegistry[k]["accelerator"] for k in kinds if k in known]
    found = [a for a in found if a.is_available()]
    _require(
        bool(found) or name == "auto",
        "trainer.accelerator",
        f"{name!r} is not available on this machine (use auto or cpu)",
    )
    if not found:  # auto, and no accelerator Lightning knows is available: the CPU
        _cpu_devices(devices)
        return
    count = max(a.auto_device_count() for a in found)
    wanted = max(devices) + 1 if isinstance(devices, list) else devices
    _require(
        not isinstance(wanted, int) or wanted <= count,
        "trainer.devices",
        f"asks for {devices!r} but this machine has {count} {name} device(s)",
    )
