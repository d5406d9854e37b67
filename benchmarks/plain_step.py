"""The plain loop's training step (`GroupedDeepKoopman` with one member, the job's batches) on
1 and on 2 torch threads: milliseconds per step (loss, backward, optimiser step), and whether
two runs from the same weights end equal with and without deterministic kernels.

    python benchmarks/plain_step.py [--threads 1 2] [--steps 12] [OVERRIDE ...]

e.g. ``experiment=promoter`` (the job's own config; the default job's model otherwise).
"""

from __future__ import annotations

import argparse
import copy
import time
from collections.abc import Sequence

import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from ssprog.conf import CONF_DIR
from ssprog.config.validate import estimator_node, validate
from ssprog.models.ensemble import GroupedDeepKoopman
from ssprog.seeding import seed_everything
from ssprog.stages.data import prepare_data
from ssprog.training.ensemble import _batches


def steps(net0, data, optimizer, batch_size: int, n: int) -> tuple[torch.Tensor, float]:
    """``n`` steps from a copy of ``net0``: its parameters after them, and ms per step."""
    net = copy.deepcopy(net0)
    grouped = GroupedDeepKoopman([net], share_lifts=True)
    params = [p for p in grouped.parameters() if p.requires_grad]
    opt = optimizer(params=params)
    (loader,) = _batches(
        [data.train], data.x_scaler, data.u_scaler, net.horizon, batch_size, [0], None
    )
    batches = iter(loader)
    t0 = time.perf_counter()
    for _ in range(n):
        z, v = next(batches)
        loss = grouped.loss_terms(z[None], v[None])["loss"].sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    ms = (time.perf_counter() - t0) / n * 1000
    return torch.cat([p.detach().flatten() for p in params]), ms


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--steps", type=int, default=12)
    args, overrides = ap.parse_known_args(argv)
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=list(overrides))
    v = validate(cfg)
    data = prepare_data(v.data_source, v.system, cfg.dataset.n_val, cfg.dataset.n_test, 0)
    seed_everything(0)
    net = instantiate(estimator_node(cfg.model), _convert_="all")
    net.prepare(data.train, data.x_scaler, data.u_scaler, v.system)
    for threads in args.threads:
        torch.set_num_threads(threads)
        for det in (False, True):
            torch.use_deterministic_algorithms(det, warn_only=True)
            (a, ms_a), (b, ms_b) = (
                steps(net, data, v.optimizer, cfg.dataset.batch_size, args.steps) for _ in range(2)
            )
            print(
                f"threads={threads} deterministic={det}: {ms_a:.1f} / {ms_b:.1f} ms per step, "
                f"two runs differ by {float((a - b).abs().max()):.3g}",
                flush=True,
            )


if __name__ == "__main__":
    main()
