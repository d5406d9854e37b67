"""Ensembles trained as one batched model (`ssprog.training.ensemble.fit_grouped`, the job's
``model.ensemble_training=batched``): the same members as K sequential Lightning fits (in
float64), written back into ordinary `DeepKoopman` modules, each with its own best epoch."""

from __future__ import annotations

import copy
import functools
import subprocess
import sys
from pathlib import Path

import mlflow
import pytest
import torch
from conftest import compose_config
from torch.utils.data import DataLoader, TensorDataset

from ssprog.config.validate import ConfigError, validate
from ssprog.data.batches import windows
from ssprog.data.datamodule import TrajectoryDataModule
from ssprog.models.contract import TrainingSetup
from ssprog.models.deepdmd import DeepKoopman
from ssprog.models.dmdc import DMDc
from ssprog.models.ensemble import GroupedDeepKoopman, distinct_rows
from ssprog.pipeline import run_job
from ssprog.stages.data import prepare_data
from ssprog.stages.ensemble import bootstrap, why_not_batched
from ssprog.training.ensemble import _Tracker, fit_grouped
from ssprog.training.lit_module import KoopmanLitModule, TrainingDiverged


@pytest.fixture(scope="module")
def tiny():
    """The tiny job's config, validated, and its data."""
    cfg = compose_config(["experiment=tiny", "model.ensemble=2", "trainer.max_epochs=3"])
    v = validate(cfg)
    data = prepare_data(v.data_source, v.system, cfg.dataset.n_val, cfg.dataset.n_test, 0)
    return cfg, v, data


def _members(v, data, k: int = 2, dtype=torch.float64) -> list:
    out = []
    for j in range(k):
        torch.manual_seed(j)
        m = v.new_estimator().to(dtype)
        m.prepare(data.train, data.x_scaler, data.u_scaler, v.system)
        out.append(m)
    return out


def _fit(cfg, v, members, datas, seeds=(0, 1), **trainer):
    tc = {**cfg.trainer, **trainer}
    return fit_grouped(
        members,
        [d.train for d in datas],
        datas[0].val,
        datas[0].x_scaler,
        datas[0].u_scaler,
        v.optimizer,
        v.scheduler,
        tc,
        cfg.dataset.batch_size,
        list(seeds),
    )


def _val_error(net, data) -> float:
    """The member's own validation multi-step error, as its Lightning fit measures it."""
    lit = KoopmanLitModule(net, None, data.x_scaler)
    z = torch.as_tensor(data.x_scaler.transform(data.val.X), dtype=net.Kx.dtype)
    u = torch.as_tensor(data.u_scaler.transform(data.val.U), dtype=net.Kx.dtype)
    with torch.no_grad():
        return float(lit.multistep_error(z, u, torch.as_tensor(data.val.X, dtype=net.Kx.dtype)))


def _float64_datamodule(monkeypatch) -> None:
    """Training batches and the Lightning datamodule's tensors in float64 (a float64
    sequential fit to compare)."""

    def scaled(x, u, x_scaler, u_scaler):
        return [
            torch.as_tensor(x_scaler.transform(x), dtype=torch.float64),
            torch.as_tensor(u_scaler.transform(u), dtype=torch.float64),
        ]

    def whole(self, data):
        z, u = scaled(data.X, data.U, self.x_scaler, self.u_scaler)
        ds = TensorDataset(z, u, torch.as_tensor(data.X, dtype=torch.float64))
        return DataLoader(ds, batch_size=len(ds))

    monkeypatch.setattr("ssprog.data.batches.scaled", scaled)
    monkeypatch.setattr(TrajectoryDataModule, "_whole", whole)


def test_batched_members_equal_sequential_lightning_fits_on_their_bootstraps(
    tiny, tmp_path, monkeypatch
):
    """Bootstrap resamples per member, seeded batches per member, the scheduler and the best
    checkpoint: the grouped fit gives each member the weights of its own Lightning fit."""
    cfg, v, data = tiny
    _float64_datamodule(monkeypatch)
    datas = [bootstrap(data, j) for j in range(2)]
    assert (datas[0].train.X != datas[1].train.X).any()  # each member its own resample
    batched = _members(v, data)
    sequential = copy.deepcopy(batched)
    facts = _fit(cfg, v, batched, datas)
    for j, net in enumerate(sequential):
        setup = TrainingSetup(
            v.optimizer,
            v.scheduler,
            {**cfg.trainer, "reuse_lifts": True},
            cfg.dataset.batch_size,
            j,
            tmp_path / f"m{j}",
        )
        own = net.fit(datas[j].train, data.x_scaler, data.u_scaler, val=data.val, setup=setup)
        assert facts[j]["best_val_multistep_rel_err"] == pytest.approx(
            own["best_val_multistep_rel_err"], rel=1e-7
        )
        assert facts[j]["epochs"] == own["epochs"] == 3
        for (name, p), q in zip(net.named_parameters(), batched[j].parameters(), strict=True):
            torch.testing.assert_close(q, p, rtol=1e-6, atol=1e-8, msg=name)
    assert not torch.equal(batched[0].Kx, batched[1].Kx)


def test_each_member_keeps_its_own_best_epoch_and_is_written_back(tiny, tmp_path):
    """Per epoch the members' validation errors go to the hook; each member ends with the
    weights of its own best epoch (its returned module measures that error again), and its
    checkpoint names that epoch."""
    cfg, v, data = tiny
    members = _members(v, data, 3, torch.float32)
    seen: list[dict] = []
    dirs = [tmp_path / f"m{j}" for j in range(3)]
    facts = fit_grouped(
        members,
        [data.train] * 3,
        data.val,
        data.x_scaler,
        data.u_scaler,
        functools.partial(torch.optim.Adam, lr=0.05),
        None,
        {**cfg.trainer, "max_epochs": 6},
        cfg.dataset.batch_size,
        [0, 1, 2],
        dirs,
        lambda metrics, step: seen.append(metrics),
    )
    assert len(seen) == 6  # lr 0.05 without a schedule: errors that go up and down
    for j, net in enumerate(members):
        key = "val_multistep_rel_err" if j == 0 else f"member{j}_val_multistep_rel_err"
        history = [m[key] for m in seen]
        best = min(history)
        assert facts[j]["best_val_multistep_rel_err"] == pytest.approx(best, rel=1e-6)
        assert _val_error(net, data) == pytest.approx(best, rel=1e-5)  # written back
        ckpt = torch.load(dirs[j] / "best.ckpt", weights_only=True)
        assert ckpt["epoch"] == history.index(best)
        torch.testing.assert_close(ckpt["state_dict"]["net.Kx"], net.Kx.detach())
        assert (dirs[j] / "last.ckpt").is_file()


@pytest.mark.parametrize("per_member", [False, True])
def test_lifting_distinct_rows_once_gives_the_same_losses_and_gradients(tiny, per_member):
    """Overlapping windows and repeated step inputs: each distinct row through the nets once
    (`GroupedDeepKoopman.unique_rows`) changes nothing but the summation order."""
    cfg, v, data = tiny
    nets = _members(v, data, 3)
    X, U = windows(data.train, cfg.model.horizon)
    z = torch.as_tensor(data.x_scaler.transform(X[:40]), dtype=torch.float64)
    u = torch.as_tensor(data.u_scaler.transform(U[:40]), dtype=torch.float64)
    if per_member:  # each member its own batch, as with bootstrap resamples
        idx = torch.stack(
            [torch.randperm(40, generator=torch.Generator().manual_seed(j)) for j in range(3)]
        )
        z, u = z[idx], u[idx]
    uniq, inv = distinct_rows(z)
    assert len(uniq) < 0.8 * z[..., 0].numel() / (3 if per_member else 1)  # the path is taken
    torch.testing.assert_close(uniq[inv], z.reshape(-1, z.shape[-1]), rtol=0, atol=0)
    got = {}
    for flag in (True, False):
        g = GroupedDeepKoopman(copy.deepcopy(nets), unique_rows=flag)
        loss = g.losses(z, u)
        loss.sum().backward()
        got[flag] = (loss.detach(), [p.grad for p in g.parameters()])
    torch.testing.assert_close(got[True][0], got[False][0], rtol=1e-12, atol=0)
    for a, b in zip(got[True][1], got[False][1], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-13)


def test_tracker_stops_each_member_on_its_own_patience():
    """ModelCheckpoint's and EarlyStopping's rules per member: an overflow counts as inf, a
    stopped member's later epochs change nothing."""
    t = _Tracker(3, patience=2)
    inf = float("inf")
    rows = [[inf, 1.0, 3.0], [2.0, 0.5, 2.9], [2.5, 0.6, 3.0], [2.4, 0.7, 2.0], [1.0, 0.1, 2.5]]
    for epoch, row in enumerate(rows):
        t.update(torch.tensor(row), epoch)
    assert t.best.tolist() == [2.0, 0.5, 2.0]
    assert t.best_epoch == [1, 1, 3]
    assert t.stopped_at == [4, 4, None]  # members 0 and 1 waited 2 epochs after epoch 1
    assert t.exploded == [[], [], []]


def test_batched_fit_is_deterministic_and_names_a_diverged_member(tiny):
    cfg, v, data = tiny
    a, b = _members(v, data, 2, torch.float32), _members(v, data, 2, torch.float32)
    _fit(cfg, v, a, [data, data], max_epochs=2)
    _fit(cfg, v, b, [data, data], max_epochs=2)
    for x, y in zip(a, b, strict=True):
        for p, q in zip(x.parameters(), y.parameters(), strict=True):
            assert torch.equal(p, q)
    bad = _members(v, data, 2, torch.float32)
    with torch.no_grad():
        bad[1].Ku.fill_(float("nan"))
    with pytest.raises(
        TrainingDiverged, match=r"at epoch 0 \(step 0\) of ensemble member\(s\) \[1\]"
    ):
        _fit(cfg, v, bad, [data, data], max_epochs=1)


def test_which_ensembles_train_batched(tiny):
    assert why_not_batched(tiny[1].estimator) is None
    assert why_not_batched(DeepKoopman(5, 2, mixed="sep_ux")) is None
    assert "model.mixed=full" in why_not_batched(DeepKoopman(5, 2, mixed="full"))
    assert why_not_batched(DeepKoopman(5, 2, conserve=True, rest_weight=1.0)) is None
    sep = DeepKoopman(5, 2, mixed="sep_ux", conserve=True)
    assert "model.conserve with model.mixed=sep_ux" in why_not_batched(sep)
    assert "not deepDMD" in why_not_batched(DMDc(5, 2))
    with pytest.raises(ConfigError, match="^model.ensemble_training: must be batched or"):
        validate(compose_config(["experiment=tiny", "model.ensemble_training=fast"]))


@pytest.mark.slow
def test_a_two_member_job_trains_batched(store):
    run_job(
        compose_config(
            [
                "experiment=tiny",
                "model.ensemble=2",
                "model.bootstrap=true",
                "tracking.run_name=batched",
                f"tracking.tracking_uri={store}",
            ]
        )
    )
    client = mlflow.MlflowClient(store)
    exp = client.get_experiment_by_name("ssprog").experiment_id
    (run,) = client.search_runs([exp])
    assert run.info.status == "FINISHED"
    assert run.data.tags["ensemble_training"] == "batched"
    m = run.data.metrics
    for key in ("best_val_multistep_rel_err", "member1_best_val_multistep_rel_err", "epochs"):
        assert key in m
    assert m["member0_test_multistep_rel_err"] != m["member1_test_multistep_rel_err"]
    assert len(client.get_metric_history(run.info.run_id, "val_multistep_rel_err")) == 3
    assert len(client.get_metric_history(run.info.run_id, "member1_val_multistep_rel_err")) == 3
    arts = {a.path for a in client.list_artifacts(run.info.run_id, "checkpoints/member1")}
    assert {"checkpoints/member1/best.ckpt", "checkpoints/member1/last.ckpt"} <= arts
    assert "model/member1/koopman.pt" in {
        a.path for a in client.list_artifacts(run.info.run_id, "model/member1")
    }
    figs = {Path(a.path).name for a in client.list_artifacts(run.info.run_id, "figures")}
    assert "training_curves.png" in figs


@pytest.mark.slow
def test_one_model_in_the_plain_loop_equals_its_lightning_fit(store):
    """``trainer.loop=plain``: one deepDMD model trains in the grouped loop (K = 1), with the
    Lightning fit's batches, curves and checkpoints, and its numbers up to float32 round-off;
    bad values and a resume are refused naming the key."""
    for loop in ("plain", "lightning"):
        cfg = ["experiment=tiny", f"trainer.loop={loop}", f"tracking.run_name={loop}"]
        run_job(compose_config([*cfg, f"tracking.tracking_uri={store}"]))
    client = mlflow.MlflowClient(store)
    exp = client.get_experiment_by_name("ssprog").experiment_id
    runs = {r.info.run_name: r for r in client.search_runs([exp])}
    plain, light = runs["plain"], runs["lightning"]
    assert plain.info.status == light.info.status == "FINISHED"
    assert "ensemble_training" not in plain.data.tags
    for key in ("test_multistep_rel_err", "best_val_multistep_rel_err", "regret"):
        assert plain.data.metrics[key] == pytest.approx(light.data.metrics[key], rel=1e-5)
    histories = [
        client.get_metric_history(r.info.run_id, "val_multistep_rel_err") for r in (plain, light)
    ]
    curves = [[m.value for m in h] for h in histories]
    assert len(curves[0]) == len(curves[1]) == 3
    assert curves[0] == pytest.approx(curves[1], rel=1e-5)
    assert [m.step for m in histories[0]] == [m.step for m in histories[1]]  # optimiser steps
    arts = {a.path for a in client.list_artifacts(plain.info.run_id, "checkpoints")}
    assert {"checkpoints/best.ckpt", "checkpoints/last.ckpt"} <= arts
    with pytest.raises(ConfigError, match="^trainer.loop: must be lightning or plain"):
        validate(compose_config(["experiment=tiny", "trainer.loop=fast"]))
    with pytest.raises(ConfigError, match="^resume: a trainer.loop=plain run cannot be resumed"):
        validate(compose_config(["experiment=tiny", "trainer.loop=plain", "resume=abc"]))


_PROBE = """
import atexit, runpy, sys
names = lambda: sorted(m for m in sys.modules if m.startswith("lightning"))
atexit.register(lambda: print("LIGHTNING", names()))
sys.argv = ["ssprog", *sys.argv[1:]]
runpy.run_module("ssprog", run_name="__main__")
"""


@pytest.mark.slow
@pytest.mark.parametrize("members", [1, 2])
def test_a_plain_loop_job_never_imports_lightning(store, tmp_path, members):
    """A ``trainer.loop=plain`` job and a batched ensemble run without Lightning (its import
    alone takes seconds); the run finishes with its curves."""
    args = ["experiment=tiny", "trainer.loop=plain", f"model.ensemble={members}"]
    args += [f"tracking.tracking_uri={store}", "tracking.figures=false", "hydra.run.dir=."]
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, *args], cwd=tmp_path, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == "LIGHTNING []"
    run = mlflow.MlflowClient(store).search_runs(
        [mlflow.MlflowClient(store).get_experiment_by_name("ssprog").experiment_id]
    )[0]
    assert run.info.status == "FINISHED"
    assert len(mlflow.MlflowClient(store).get_metric_history(run.info.run_id, "train_loss")) == 3


def test_stop_when_sees_the_current_weights_and_ends_training(tiny):
    """``stop_when(epochs)`` is called after every epoch with the members holding that epoch's
    weights (each member's own validation error, as the hook logged it), and a true answer
    ends the fit there."""
    cfg, v, data = tiny
    members = _members(v, data, 2, torch.float32)
    seen: list[dict] = []
    asked: list[tuple[int, float, float]] = []

    def stop_when(epochs: int) -> bool:
        asked.append((epochs, _val_error(members[0], data), _val_error(members[1], data)))
        return epochs == 2

    fit_grouped(
        members,
        [data.train] * 2,
        data.val,
        data.x_scaler,
        data.u_scaler,
        v.optimizer,
        v.scheduler,
        {**cfg.trainer, "max_epochs": 5},
        cfg.dataset.batch_size,
        [0, 1],
        None,
        lambda metrics, step: seen.append(metrics),
        stop_when=stop_when,
    )
    assert [a[0] for a in asked] == [1, 2] and len(seen) == 2
    for (_, e0, e1), m in zip(asked, seen, strict=True):
        assert e0 == pytest.approx(m["val_multistep_rel_err"], rel=1e-5)
        assert e1 == pytest.approx(m["member1_val_multistep_rel_err"], rel=1e-5)
