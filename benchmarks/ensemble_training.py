"""A deepDMD ensemble trained batched against K sequential fits.

    python benchmarks/ensemble_training.py [--members 5] [--epochs 5] [--seed 0] [--threads 1]

Data, model, optimiser and batch size are the default job's (IFFL `step_inputs`, additive
`deepdmd`, Adam lr 1e-2, batch 128, training windows of ``model.horizon`` steps), composed
from the config tree. Member k starts from ``torch.manual_seed(seed + k)``. Both variants
see the same shuffled batches per epoch and run without Lightning (loss, backward, Adam):

* sequential: K loops of one member each (`DeepKoopman.loss`), one Adam per member;
* vmap: `torch.func.stack_module_state` + `functional_call` + `vmap` of `DeepKoopman.loss` over
  the member axis (`VmapEnsemble` below), one Adam on the stacked parameters;
* grouped: `ssprog.models.ensemble.GroupedDeepKoopman` (batched matmuls over a member axis),
  one Adam; also with ``share_lifts=False`` (grouped-same: the rollout lifts z_0 and v again,
  as `DeepKoopman.loss` does), to separate batching from that saving.

Each variant runs ``--repeats`` times in alternating order (sequential, vmap, grouped,
grouped-same, sequential, ...). Checks printed: every variant's member losses on the first
batch (same initial weights) against the sequential ones, and after training the largest
relative gap of the final epoch losses and of the weights against the sequential fits.

``--job`` times the job's own fit stage instead (no MLflow), in one process:

    python benchmarks/ensemble_training.py --job [--members 5] [--epochs 10] [--rounds 2]
        [--bootstrap] [OVERRIDE ...]

* one: the single-model job's fit (`ssprog.stages.fit.fit_model`, Lightning, the trainer
  options of the config);
* sequential: ``model.ensemble_training=sequential``, K such fits (member k seeded seed + k);
* batched: ``model.ensemble_training=batched`` (`ssprog.stages.ensemble.fit_batched`).

Rounds alternate the order (one, sequential, batched, then batched, sequential, one, ...) so
that drift of a shared machine cancels; early stopping is off (every variant runs
``--epochs``). Printed: seconds per variant and round, batched / one and sequential / one,
and every member's best validation error per variant (batched and sequential members see
the same batches; they differ by float32 round-off and the reused lifts).
"""

from __future__ import annotations

import argparse
import copy
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import lightning as L
import numpy as np
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import DictConfig
from torch import Tensor
from torch.func import functional_call, stack_module_state, vmap

from ssprog.conf import CONF_DIR
from ssprog.config.validate import estimator_node, validate
from ssprog.data.batches import windows
from ssprog.data.trajectories import Standardizer, split_trajectories
from ssprog.models.contract import TrainingSetup
from ssprog.models.deepdmd import DeepKoopman
from ssprog.models.ensemble import GroupedDeepKoopman, ensemble_epoch
from ssprog.stages.data import prepare_data
from ssprog.stages.ensemble import bootstrap, fit_batched
from ssprog.stages.fit import fit_model

Orders = list[list[Tensor]]  # index batches per epoch


def default_setup(seed: int) -> tuple[DictConfig, Tensor, Tensor, tuple]:
    """The default job's config and its scaled float32 training windows (z, v)."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("config", overrides=[f"seed={seed}"])
    system = validate(cfg).system
    data = instantiate(cfg.dataset.generator, system=system, seed=seed, _convert_="all")
    sp = split_trajectories(data.n_trajectories, cfg.dataset.n_val, cfg.dataset.n_test, seed)
    train = data.subset(sp.train)
    xs, us = Standardizer.fit(train.X), Standardizer.fit(train.U)
    X, U = windows(train, cfg.model.horizon)
    z = torch.as_tensor(xs.transform(X), dtype=torch.float32)
    v = torch.as_tensor(us.transform(U), dtype=torch.float32)
    return cfg, z, v, (xs, us, train)


def make_members(cfg: DictConfig, k: int, seed: int, fit_data: tuple) -> list[DeepKoopman]:
    """K default members, member k initialised from seed + k."""
    xs, us, train = fit_data
    members = []
    for i in range(k):
        torch.manual_seed(seed + i)
        net = instantiate(estimator_node(cfg.model), _convert_="all")
        net.fit_observables(xs.transform(train.X), us.transform(train.U), xs, us)
        members.append(net)
    return members


def batch_orders(n: int, batch: int, epochs: int, seed: int) -> Orders:
    """Shuffled index batches per epoch (as the datamodule's seeded DataLoader)."""
    gen = torch.Generator().manual_seed(seed)
    return [list(torch.randperm(n, generator=gen).split(batch)) for _ in range(epochs)]


def run_sequential(
    members0: list[DeepKoopman], optimizer: Callable, z: Tensor, v: Tensor, orders: Orders
) -> dict:
    """K sequential training loops; seconds in all, per member, final epoch mean losses."""
    members, seconds, final = copy.deepcopy(members0), [], []
    for net in members:
        opt = optimizer(params=net.parameters())
        t0 = time.perf_counter()
        for batches in orders:
            total = torch.zeros(())
            for idx in batches:
                loss = net.loss(z[idx], v[idx])["loss"]
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += loss.detach() * len(idx)
        seconds.append(time.perf_counter() - t0)
        final.append(float(total) / len(z))
    return {"seconds": sum(seconds), "per_member": seconds, "final": final, "nets": members}


class _LossOf(torch.nn.Module):
    """``net.loss(z, v)["loss"]`` as a forward, for `functional_call`."""

    def __init__(self, net: DeepKoopman) -> None:
        super().__init__()
        self.net = net

    def forward(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return self.net.loss(z, v)["loss"]


class VmapEnsemble:
    """`DeepKoopman.loss` vmapped over stacked member parameters."""

    def __init__(self, members: list[DeepKoopman]) -> None:
        self.members = members
        wrapped = [_LossOf(m) for m in members]
        self.params, self.buffers = stack_module_state(wrapped)
        self._template = copy.deepcopy(wrapped[0]).to("meta")
        self._fn = vmap(self._one, in_dims=(0, 0, None, None))

    def __len__(self) -> int:
        return len(self.members)

    def _one(self, params: dict, buffers: dict, z: Tensor, v: Tensor) -> Tensor:
        return functional_call(self._template, (params, buffers), (z, v))

    def parameters(self) -> list[torch.Tensor]:
        return list(self.params.values())

    def losses(self, z: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        return self._fn(self.params, self.buffers, z, v)

    @torch.no_grad()
    def write_back(self) -> list[DeepKoopman]:
        for k, m in enumerate(self.members):
            for name, p in m.named_parameters():
                p.copy_(self.params[f"net.{name}"][k])
        return self.members


BATCHED = {
    "vmap": VmapEnsemble,
    "grouped": GroupedDeepKoopman,
    "grouped-same": lambda ms: GroupedDeepKoopman(ms, share_lifts=False),
}


def run_batched(
    kind: str,
    members0: list[DeepKoopman],
    optimizer: Callable,
    z: Tensor,
    v: Tensor,
    orders: Orders,
) -> dict:
    """One batched training loop over the stacked members."""
    ens = BATCHED[kind](copy.deepcopy(members0))
    opt = optimizer(params=ens.parameters())
    t0 = time.perf_counter()
    for batches in orders:
        final = ensemble_epoch(ens, opt, z, v, batches)
    seconds = time.perf_counter() - t0
    return {"seconds": seconds, "final": final.tolist(), "nets": ens.write_back()}


def start_losses(
    kind: str, members: list[DeepKoopman], z: Tensor, v: Tensor, idx: Tensor
) -> np.ndarray:
    """The members' losses on one batch: one by one (``sequential``) or batched."""
    with torch.no_grad():
        if kind == "sequential":
            return np.array([float(m.loss(z[idx], v[idx])["loss"]) for m in members])
        return BATCHED[kind](copy.deepcopy(members)).losses(z[idx], v[idx]).numpy()


@torch.no_grad()
def weight_gap(a: list[DeepKoopman], b: list[DeepKoopman]) -> float:
    """Largest relative difference of any parameter tensor between paired members."""
    gaps = [
        float((p - q).abs().max() / q.abs().max().clamp_min(1e-12))
        for x, y in zip(a, b, strict=True)
        for p, q in zip(x.parameters(), y.parameters(), strict=True)
    ]
    return max(gaps)


def job_setup(seed: int, epochs: int, overrides: list[str]) -> tuple:
    """The job's validated config (early stopping off, ``epochs`` epochs) and prepared data."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(
            "config",
            overrides=[
                f"seed={seed}",
                f"trainer.max_epochs={epochs}",
                "trainer.early_stopping_patience=null",
                "trainer.enable_progress_bar=false",
                *overrides,
            ],
        )
    v = validate(cfg.copy())
    data = prepare_data(v.data_source, v.system, cfg.dataset.n_val, cfg.dataset.n_test, seed)
    return cfg, data


def job_members(cfg: DictConfig, k: int) -> list:
    """K members as the job builds them: member j after seeding with seed + j."""
    out = []
    for j in range(k):
        L.seed_everything(cfg.seed + j, workers=True, verbose=False)
        out.append(validate(cfg.copy()).estimator)
    return out


def time_job_fit(kind: str, cfg: DictConfig, data, k: int, use_bootstrap: bool) -> dict:
    """Seconds of one fit stage (``one``, ``sequential`` or ``batched``) and the members'
    best validation errors."""
    v = validate(cfg.copy())
    n = 1 if kind == "one" else k
    members = job_members(cfg, n)
    datas = [bootstrap(data, cfg.seed + j) if use_bootstrap else data for j in range(n)]
    tmp = Path(tempfile.mkdtemp(prefix="ens-bench-"))

    def setup(j: int) -> TrainingSetup:
        return TrainingSetup(
            v.optimizer,
            v.scheduler,
            cfg.trainer,
            cfg.dataset.batch_size,
            cfg.seed + j,
            tmp / f"member{j}",
        )

    t0 = time.perf_counter()
    if kind == "batched":
        fits = fit_batched(
            members,
            datas,
            v.system,
            setup(0),
            [cfg.seed + j for j in range(n)],
            [tmp / f"member{j}" for j in range(n)],
        )
    else:
        pairs = enumerate(zip(members, datas, strict=True))
        fits = [fit_model(m, d, v.system, setup(j)) for j, (m, d) in pairs]
    seconds = time.perf_counter() - t0
    shutil.rmtree(tmp, ignore_errors=True)
    return {"seconds": seconds, "val": [f.info["best_val_multistep_rel_err"] for f in fits]}


def main_job(args: argparse.Namespace) -> None:
    """``--job``: the fit stage of the job, one member / K sequential / K batched."""
    cfg, data = job_setup(args.seed, args.epochs, args.overrides)
    print(
        f"job fit stage: K={args.members}, {args.epochs} epochs, bootstrap {args.bootstrap}, "
        f"overrides {args.overrides}, torch threads {torch.get_num_threads()}, "
        f"torch {torch.__version__}"
    )
    kinds = ["one", "sequential", "batched"]
    runs: dict[str, list[dict]] = {k: [] for k in kinds}
    for r in range(args.rounds):
        for kind in kinds if r % 2 == 0 else kinds[::-1]:
            out = time_job_fit(kind, cfg, data, args.members, args.bootstrap)
            runs[kind].append(out)
            print(f"round {r + 1} {kind:10s}: {out['seconds']:.1f} s")
    for r in range(args.rounds):
        one = runs["one"][r]["seconds"]
        print(
            f"round {r + 1}: batched / one = {runs['batched'][r]['seconds'] / one:.2f}, "
            f"sequential / one = {runs['sequential'][r]['seconds'] / one:.2f}, "
            f"batched / sequential = "
            f"{runs['batched'][r]['seconds'] / runs['sequential'][r]['seconds']:.2f}"
        )
    for kind in kinds:
        print(f"best val error {kind:10s}: {np.round(runs[kind][-1]['val'], 5).tolist()}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--members", type=int, default=5)
    ap.add_argument("--epochs", type=int, default=None, help="default 5 (loops), 10 (--job)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--job", action="store_true", help="time the job's fit stage")
    ap.add_argument("--rounds", type=int, default=2, help="--job: rounds in alternating order")
    ap.add_argument("--bootstrap", action="store_true", help="--job: model.bootstrap=true")
    ap.add_argument("overrides", nargs="*", help="--job: config overrides")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.job:
        args.epochs = args.epochs or 10
        main_job(args)
        return
    args.epochs = args.epochs or 5
    cfg, z, v, fit_data = default_setup(args.seed)
    members = make_members(cfg, args.members, args.seed, fit_data)
    optimizer = instantiate(cfg.optimizer)
    orders = batch_orders(len(z), cfg.dataset.batch_size, args.epochs, args.seed)
    print(
        f"data: {len(z)} windows of {v.shape[1]} steps, batch {cfg.dataset.batch_size} "
        f"({len(orders[0])} steps/epoch); K={args.members}, {args.epochs} epochs, "
        f"torch threads {torch.get_num_threads()}, torch {torch.__version__}"
    )
    seq0 = start_losses("sequential", members, z, v, orders[0][0])
    print(f"start losses sequential   {np.round(seq0, 7).tolist()}")
    for kind in BATCHED:
        got = start_losses(kind, members, z, v, orders[0][0])
        print(f"  {kind:12s} max rel diff {(np.abs(got - seq0) / np.abs(seq0)).max():.2e}")
    runs: dict[str, list] = {"sequential": [], **{k: [] for k in BATCHED}}
    for r in range(args.repeats):
        for kind in runs:
            if kind == "sequential":
                out = run_sequential(members, optimizer, z, v, orders)
                one = np.mean(out["per_member"]) / args.epochs
                extra = f", one member {one:.3f} s/epoch"
            else:
                out, extra = run_batched(kind, members, optimizer, z, v, orders), ""
            runs[kind].append(out)
            per_epoch = out["seconds"] / args.epochs
            print(f"run {r + 1} {kind:12s}: {per_epoch:.3f} s/epoch (all members){extra}")
    report(runs, args.epochs)


def report(runs: dict, epochs: int) -> None:
    """Ratios per repeat and the end-of-training agreement with the sequential fits."""
    seq = runs["sequential"]
    for kind in [k for k in runs if k != "sequential"]:
        for r, (s, b) in enumerate(zip(seq, runs[kind], strict=True)):
            one = np.mean(s["per_member"])
            print(
                f"run {r + 1} {kind:12s}: batched/sequential = {b['seconds'] / s['seconds']:.3f}, "
                f"batched/one member = {b['seconds'] / one:.3f}"
            )
        s, b = seq[-1], runs[kind][-1]
        gap = np.abs(np.array(b["final"]) - s["final"]) / np.abs(s["final"])
        print(
            f"  after {epochs} epochs vs sequential: max rel diff of epoch losses {gap.max():.2e}, "
            f"of weights {weight_gap(b['nets'], s['nets']):.2e}"
        )
    print(f"final epoch losses sequential {np.round(seq[-1]['final'], 6).tolist()}")


if __name__ == "__main__":
    main()
