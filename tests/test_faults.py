"""Faults during a run: each one stops the job, is reported as what it is (never as a result),
leaves the run FAILED or KILLED with the reason, and keeps everything logged before it."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import compose_config
from runstate import DMDC, FAST, artifacts, history, load_json, only_run
from test_properties import _random_model

import ssprog.stages.verify as verify_stage
from ssprog.models.deepdmd import DeepKoopman
from ssprog.models.dmdc import DMDc
from ssprog.pipeline import run_job
from ssprog.programming.objectives import TargetState
from ssprog.programming.solve import solve_program
from ssprog.programming.steady_state import AssumptionViolation, SteadyStateMap
from ssprog.systems.iffl import IFFL
from ssprog.training.lit_module import KoopmanLitModule, TrainingDiverged
from ssprog.verification import NoSteadyState


def at_epoch_start(monkeypatch, epoch: int, action) -> None:
    """Run ``action(lit_module)`` at the start of training epoch ``epoch`` and later ones."""

    def hook(self: KoopmanLitModule) -> None:
        if self.current_epoch >= epoch:
            action(self)

    monkeypatch.setattr(KoopmanLitModule, "on_train_epoch_start", hook)


def poison_validation_rollouts(monkeypatch, poisoned, calls: list | None = None) -> None:
    """Make the validation rollouts (run without grad) of a net overflow to inf wherever
    ``poisoned(net)`` holds; each poisoned call is counted in ``calls``."""
    original = DeepKoopman.rollout

    def rollout(self, z0, v):
        out = original(self, z0, v)
        if not torch.is_grad_enabled() and poisoned(self):
            if calls is not None:
                calls.append(1)
            out = out * float("inf")
        return out

    monkeypatch.setattr(DeepKoopman, "rollout", rollout)


def assert_no_result(run, store) -> None:
    """No u*, no regret: a failed job presents nothing as a result; its programming.json says
    why it stopped."""
    assert "regret" not in run.data.metrics and "u_star_0" not in run.data.metrics
    assert run.data.tags.get("program_status") != "ok"
    prog = load_json(store, run.info.run_id, "programming.json")
    assert prog["status"] in ("failed", "interrupted", "refused", "no steady state reached")
    assert prog["reason"] and "regret" not in prog


# ---- divergent training -----------------------------------------------------------------------


@pytest.mark.slow
def test_huge_learning_rate_stops_at_once(tiny, store):
    with pytest.raises(TrainingDiverged, match="non-finite training loss at epoch 0"):
        run_job(compose_config([*tiny, *FAST, "optimizer.lr=1e6"]))
    run = only_run(store)
    assert run.info.status == "FAILED"
    assert run.data.tags["error"].startswith(
        "TrainingDiverged: non-finite training loss at epoch 0 (step "
    )
    assert {"config.yaml", "split.json"} <= artifacts(store, run.info.run_id)
    assert_no_result(run, store)


@pytest.mark.slow
@pytest.mark.parametrize(
    "what, patience, message, calls",
    [
        ("loss", 3, "non-finite training loss at epoch 1", 1),
        ("predictions", 1, "non-finite validation multi-step error at epoch 1", 1),
        ("predictions", 2, "non-finite validation multi-step error in epochs 1-2", 2),
    ],
)
def test_divergence_after_an_epoch_keeps_what_was_logged(
    tiny, store, monkeypatch, what, patience, message, calls
):
    """NaN loss from epoch 1 on stops training at once; exploding multi-step predictions stop
    it after trainer.diverge_patience epochs in a row. The run is FAILED naming the epochs, and
    epoch 0's metrics and checkpoint are kept."""
    poisoned_calls = []
    at_epoch_start(monkeypatch, 1, lambda lit: setattr(lit.net, "_poisoned", True))
    if what == "loss":
        original = DeepKoopman.loss

        def loss(self, z, v):
            terms = original(self, z, v)
            if getattr(self, "_poisoned", False):
                poisoned_calls.append(1)
                terms = {**terms, "loss": terms["loss"] * float("nan")}
            return terms

        monkeypatch.setattr(DeepKoopman, "loss", loss)
    else:
        poison_validation_rollouts(
            monkeypatch, lambda net: getattr(net, "_poisoned", False), poisoned_calls
        )

    with pytest.raises(TrainingDiverged, match=message):
        run_job(
            compose_config(
                [*tiny, *FAST, f"trainer.diverge_patience={patience}", "trainer.max_epochs=4"]
            )
        )
    assert len(poisoned_calls) == calls  # stopped at the first (patience-th) non-finite value
    run = only_run(store)
    rid = run.info.run_id
    assert run.info.status == "FAILED" and message in run.data.tags["error"]
    assert run.data.tags["error_type"] == "TrainingDiverged"
    vals = [v for _, v in history(store, rid, "val_multistep_rel_err")]
    assert np.isfinite(vals[0]) and all(v > 1e300 for v in vals[1:])  # epoch 0 kept
    assert len(history(store, rid, "train_loss")) >= 1
    assert "checkpoints/last.ckpt" in artifacts(store, rid)
    assert_no_result(run, store)


@pytest.mark.slow
def test_overflowing_rollouts_in_one_epoch_do_not_fail_the_run(tiny, store, monkeypatch):
    """Validation rollouts that overflow in epoch 0 only (an untrained model) are logged as
    inf and training goes on; the best checkpoint is a later, finite epoch."""
    at_epoch_start(
        monkeypatch, 0, lambda lit: setattr(lit.net, "_poisoned", lit.current_epoch == 0)
    )
    poison_validation_rollouts(monkeypatch, lambda net: getattr(net, "_poisoned", False))
    run_job(compose_config([*tiny, *FAST]))
    run = only_run(store)
    vals = [v for _, v in history(store, run.info.run_id, "val_multistep_rel_err")]
    assert run.info.status == "FINISHED" and vals[0] > 1e300 and np.isfinite(vals[1:]).all()
    assert np.isclose(run.data.metrics["best_val_multistep_rel_err"], min(vals[1:]))


@pytest.mark.slow
def test_rollouts_that_overflow_in_every_epoch_fail_the_run(tiny, store, monkeypatch):
    """Fewer epochs than trainer.diverge_patience, all overflowing: FAILED, no model used."""
    poison_validation_rollouts(monkeypatch, lambda net: True)
    with pytest.raises(TrainingDiverged, match="no epoch of 2 had a finite validation"):
        run_job(compose_config([*tiny, *FAST, "trainer.max_epochs=2"]))
    run = only_run(store)
    assert run.info.status == "FAILED" and "no epoch of 2" in run.data.tags["error"]
    assert_no_result(run, store)


# ---- the learned model breaks the paper's Assumption 2 -------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "scale, reason",
    [
        (1.0, "Assumption 2 fails: Kx has an eigenvalue at 1+0j (distance to 1: 0)"),
        (1.5, "learned model is unstable: spectral radius of Kx is 1.5"),
    ],
)
def test_model_breaking_assumption2_reports_no_u_star(store, monkeypatch, scale, reason):
    original = DMDc.to_koopman

    def broken(self, x_scaler, u_scaler):
        model = original(self, x_scaler, u_scaler)
        model.Kx = scale * torch.eye(model.n_lift, dtype=torch.float64)
        return model

    monkeypatch.setattr(DMDc, "to_koopman", broken)
    with pytest.raises(AssumptionViolation, match=re.escape(reason)):
        run_job(compose_config([*DMDC, f"tracking.tracking_uri={store}"]))
    run = only_run(store)
    assert run.info.status == "FAILED" and reason in run.data.tags["error"]
    assert run.data.tags["program_status"] == "refused"
    prog = load_json(store, run.info.run_id, "programming.json")
    assert prog["status"] == "refused" and reason in prog["reason"] and "u_star" not in prog
    assert "no u* is reported" in prog["reason"]
    assert "model/koopman.pt" in artifacts(store, run.info.run_id)  # the model is kept
    assert_no_result(run, store)


def test_bilinear_model_unstable_everywhere_in_the_box_gives_no_u_star():
    """sep_ux: rho(A(u)) > 1 at every input, so the stability constraint has no feasible point."""
    model = _random_model(3, "sep_ux")
    model.Kx = model.Kx * (1.6 / 0.7)  # rho(Kx) = 1.6; the mixed term is small
    ss = SteadyStateMap(model)
    corners = torch.tensor(
        [[0.0, 0.0], [0.0, 10.0], [10.0, 0.0], [10.0, 10.0], [5.0, 5.0]], dtype=torch.float64
    )
    assert bool((ss.spectral_radius(corners) > 1).all())
    with pytest.raises(
        AssumptionViolation,
        match="no feasible input: .* the model is unstable "
        "everywhere tried in the box, no u. is reported",
    ):
        solve_program(
            ss,
            TargetState(2, "max"),
            [(0.0, 10.0), (0.0, 10.0)],
            constraints=ss.constraints(0.0),
            n_grid=5,
        )


# ---- the true ODE at u*: no steady state, or out of the physical domain ---------------------


class _Draining(IFFL):
    """IFFL with a constant outflow of x3: x3 goes negative (leaves the physical domain)."""

    def rhs(self, x, u):
        out = super().rhs(x, u)
        out[..., 3] -= 50.0
        return out


@pytest.mark.slow
@pytest.mark.parametrize(
    "fault, reason",
    [
        ("slow", "no steady state reached under u="),
        ("negative", "true system left the physical domain"),
    ],
)
def test_true_system_failing_at_u_star_is_reported_not_as_regret(store, monkeypatch, fault, reason):
    """The model and u* are fine; the true system at u* is not: reported, never a regret."""
    real = verify_stage.steady_state_or_raise
    calls = []

    def at_u_star(system, u, x0, tol, max_time):
        calls.append(np.asarray(u))
        if len(calls) == 1:  # stage 0 (premise check before training): untouched
            return real(system, u, x0, tol=tol, max_time=max_time)
        if fault == "slow":
            return real(system, u, x0, tol=tol, max_time=system.dt)
        bad = _Draining(
            params=system.params,
            input_low=system.input_low,
            input_high=system.input_high,
            dt=system.dt,
            x0=system.x0,
        )
        return real(bad, u, x0, tol=tol, max_time=max_time)

    monkeypatch.setattr(verify_stage, "steady_state_or_raise", at_u_star)
    # the fault is a too short max_time: only the plain simulation is bounded by it (a root
    # solve finds the steady state the short trajectory heads to)
    simulate = "system.steady_state=simulate"
    with pytest.raises(NoSteadyState, match=reason):
        run_job(compose_config([*DMDC, f"tracking.tracking_uri={store}", simulate]))
    assert len(calls) == 2
    run = only_run(store)
    assert run.info.status == "FAILED" and reason in run.data.tags["error"]
    assert run.data.tags["program_status"] == "no steady state reached"
    prog = load_json(store, run.info.run_id, "programming.json")
    assert prog["status"] == "no steady state reached" and reason in prog["reason"]
    assert np.allclose(prog["u_star"], calls[1])  # the model's answer is kept, as such
    assert "regret" not in prog and "true_optimum_value" not in prog
    assert_no_result(run, store)


@pytest.mark.slow
def test_true_system_without_steady_state_fails_before_training(store):
    """The premise check: a system that does not settle within max_time fails at stage 0."""
    with pytest.raises(NoSteadyState, match="within 0.4 time units"):
        run_job(
            compose_config(
                [
                    *DMDC,
                    f"tracking.tracking_uri={store}",
                    "program.verify.max_time=0.4",
                    "system.steady_state=simulate",  # the root solve is not bounded by max_time
                ]
            )
        )
    run = only_run(store)
    assert run.info.status == "FAILED" and "no steady state reached" in run.data.tags["error"]
    assert (
        load_json(store, run.info.run_id, "programming.json")["status"] == "no steady state reached"
    )
    assert "model/koopman.pt" not in artifacts(store, run.info.run_id)
    assert_no_result(run, store)


# ---- interruption, then resume into the same run -------------------------------------------


def _interrupt(how: str):
    def action(lit):
        if how == "sigterm":
            os.kill(os.getpid(), signal.SIGTERM)
        else:
            raise KeyboardInterrupt

    return action


@pytest.mark.slow
@pytest.mark.parametrize("first", ["job", "lightning"])
def test_sigterm_marks_the_run_killed_and_keeps_the_checkpoint(tiny, store, monkeypatch, first):
    """Whichever handler acts first (the job's defers while in store code, and Lightning's then
    stops the loop itself), the run ends KILLED with the same words."""
    at_epoch_start(monkeypatch, 2, _interrupt("sigterm"))
    if first == "lightning":
        monkeypatch.setattr("ssprog.tracking.in_store_call", lambda frame: True)
    # as in an interactive shell (a background job may start with SIGINT ignored)
    handlers = (
        signal.signal(signal.SIGINT, signal.default_int_handler),
        signal.signal(signal.SIGTERM, signal.SIG_DFL),
    )
    try:
        with pytest.raises(KeyboardInterrupt):
            run_job(compose_config([*tiny, *FAST]))
        # Ctrl-C works again (Lightning leaves SIGINT ignored), SIGTERM is back to default
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    finally:
        signal.signal(signal.SIGINT, handlers[0])
        signal.signal(signal.SIGTERM, handlers[1])
    run = only_run(store)
    assert run.info.status == "KILLED"
    assert run.data.tags["error"] == "interrupted: terminated by signal 15"
    assert "checkpoints/last.ckpt" in artifacts(store, run.info.run_id)


@pytest.mark.slow
def test_ctrl_c_then_resume_continues_the_same_run(tiny, store, monkeypatch):
    at_epoch_start(monkeypatch, 2, _interrupt("ctrl-c"))
    # validation error made worse each epoch: the best epoch is 0, the last one 1, and the
    # resume must start from the last
    original = KoopmanLitModule.multistep_error
    monkeypatch.setattr(
        KoopmanLitModule,
        "multistep_error",
        lambda self, *batch: original(self, *batch) + self.current_epoch,
    )
    with pytest.raises(KeyboardInterrupt):
        run_job(compose_config([*tiny, *FAST]))
    run = only_run(store)
    rid = run.info.run_id
    assert run.info.status == "KILLED" and run.data.tags["error"].startswith("interrupted")
    assert "checkpoints/last.ckpt" in artifacts(store, rid)
    before = history(store, rid, "val_multistep_rel_err")
    assert len(before) == 2  # epochs 0 and 1
    assert_no_result(run, store)

    monkeypatch.undo()
    run_job(compose_config([*tiny, *FAST, f"resume={rid}"]))
    run = only_run(store)  # no second run
    assert run.info.run_id == rid and run.info.status == "FINISHED"
    assert run.data.tags["resumed_from"] == "checkpoints/last.ckpt (epoch 1)"
    after = history(store, rid, "val_multistep_rel_err")
    assert after[:2] == before and len(after) == 3  # one more epoch (2), not a restart
    assert after[2][0] > before[1][0]  # its step continues the global step count
    assert run.data.metrics["epochs"] == 3 and np.isfinite(run.data.metrics["regret"])
    assert "error" not in run.data.tags  # FINISHED now; the interruption is history
    assert run.data.tags["previous_error"].startswith("interrupted")
    assert {"config.yaml", "config_resume.yaml", "programming.json"} <= artifacts(store, rid)


KILL_AT_EPOCH = """
import os, signal, sys
sys.path.insert(0, {tests!r})
from conftest import compose_config
from ssprog.pipeline import run_job
from ssprog.training.lit_module import KoopmanLitModule

def hook(self):
    if self.current_epoch >= 3:
        os.kill(os.getpid(), signal.SIGKILL)  # no handler runs, nothing is cleaned up

KoopmanLitModule.on_train_epoch_start = hook
run_job(compose_config({overrides!r}))
"""


@pytest.mark.slow
def test_sigkill_leaves_a_checkpoint_to_resume_from(tiny, store, tmp_path):
    """A process killed outright (SIGKILL, the OOM killer) cannot log anything at the end;
    the last checkpoint was copied into the run after every epoch, so it resumes."""
    overrides = [*tiny, *FAST, "trainer.max_epochs=6"]
    script = KILL_AT_EPOCH.format(tests=str(Path(__file__).parent), overrides=overrides)
    proc = subprocess.run(
        [sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    run = only_run(store)
    rid = run.info.run_id
    assert run.info.status == "RUNNING"  # nobody was left to mark it
    assert "checkpoints/last.ckpt" in artifacts(store, rid)
    assert len(history(store, rid, "val_multistep_rel_err")) == 3  # epochs 0-2 ran

    run_job(compose_config([*overrides, f"resume={rid}"]))
    run = only_run(store)
    assert run.info.run_id == rid and run.info.status == "FINISHED"
    # killed at the start of epoch 3: the checkpoint of epoch 2 was handed over then
    assert run.data.tags["resumed_from"] == "checkpoints/last.ckpt (epoch 2)"
    assert len(history(store, rid, "val_multistep_rel_err")) == 6
    assert run.data.metrics["epochs"] == 6 and np.isfinite(run.data.metrics["regret"])


def test_a_sigterm_waits_until_a_store_call_returns():
    """SIGTERM inside the tracking store's code (here a stand-in module named like SQLAlchemy)
    is delivered once that code has returned, so no store transaction is cut off holding its
    lock; outside it, it interrupts at once."""
    from ssprog.tracking import Terminated, _sigterm_as_interrupt, in_store_call

    fake = {"__name__": "sqlalchemy.orm.fake", "os": os, "signal": signal, "time": time}
    exec(
        "def store_write(log):\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    time.sleep(0.3)\n"
        "    log.append('written')\n",
        fake,
    )
    log: list[str] = []
    with pytest.raises(Terminated), _sigterm_as_interrupt():
        fake["store_write"](log)
        log.append("returned")
        time.sleep(10)  # interrupted here
    assert log == ["written", "returned"]
    assert not in_store_call(sys._getframe())
