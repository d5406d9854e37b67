"""What a run shows and leaves: the end-of-run summary (console and run description), the
progress display (bar on a terminal, plain epoch lines elsewhere), Lightning's quieted info
lines, the plausibility flags of the predicted steady state and the files a run leaves in its
working folder."""

from __future__ import annotations

import io
import logging
import subprocess
from pathlib import Path
from types import SimpleNamespace

import mlflow
import numpy as np
import pytest
from conftest import compose_config

from ssprog.config.validate import ConfigError, validate
from ssprog.pipeline import run_job
from ssprog.programming.objectives import TargetState
from ssprog.programming.solve import ProgramResult
from ssprog.quiet import quiet_third_party
from ssprog.recorder import programming_report, summary_lines, summary_text, ui_links
from ssprog.simulate import SteadyStateResult
from ssprog.stages.ensemble import Trust
from ssprog.stages.program import Programmed
from ssprog.stages.verify import Verified
from ssprog.systems import IFFL
from ssprog.tracking import ensure_experiment
from ssprog.training.fit import _trainer
from ssprog.training.lightning_progress import EpochLines
from ssprog.training.progress import every_n_epochs, quiet_lightning, use_progress_bar
from ssprog.verification import TrueOptimum

ROOT = Path(__file__).resolve().parents[1]


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


# progress display


def test_progress_bar_auto_follows_the_terminal_explicit_setting_wins():
    assert use_progress_bar(None, _Tty()) is True
    assert use_progress_bar(None, io.StringIO()) is False  # a log file
    assert use_progress_bar(True, io.StringIO()) is True
    assert use_progress_bar(False, _Tty()) is False


def test_trainer_without_a_terminal_writes_epoch_lines_instead_of_the_bar():
    auto = _trainer({"max_epochs": 50, "enable_progress_bar": None}, None, [])  # pytest: no tty
    assert auto.progress_bar_callback is None
    lines = [c for c in auto.callbacks if isinstance(c, EpochLines)]
    assert len(lines) == 1 and lines[0].every == 5
    forced = _trainer({"max_epochs": 50, "enable_progress_bar": True}, None, [])
    assert forced.progress_bar_callback is not None
    assert not any(isinstance(c, EpochLines) for c in forced.callbacks)


def test_default_trainer_config_leaves_the_bar_to_auto():
    assert compose_config().trainer.enable_progress_bar is None


def test_epoch_lines_every_n_epochs_with_loss_and_val_metric(caplog):
    cb = EpochLines(every_n_epochs(80), "val_multistep_rel_err")
    trainer = SimpleNamespace(current_epoch=0, max_epochs=80, callback_metrics={})
    with caplog.at_level(logging.INFO, logger="ssprog"):
        for done in range(0, 80):  # the start of epoch `done`: `done` epochs are finished
            trainer.current_epoch = done
            trainer.callback_metrics = {
                "train_loss": 0.5 / (done + 1),
                "val_multistep_rel_err": 0.1,
            }
            cb.on_train_epoch_start(trainer, None)
        trainer.current_epoch = 80
        cb.on_train_end(trainer, None)
    lines = [r.getMessage() for r in caplog.records if r.name == "ssprog"]
    assert [ln.split()[1] for ln in lines] == ["1/80", *[f"{k}/80" for k in range(8, 81, 8)]]
    assert "train_loss" in lines[0] and "val_multistep_rel_err 0.1" in lines[0]


def test_lightning_tip_and_accelerator_lines_are_dropped():
    quiet_lightning()
    logger = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    seen: list[str] = []
    handler = logging.Handler()
    handler.emit = lambda record: seen.append(record.getMessage())
    logger.addHandler(handler)
    old = logger.level
    logger.setLevel(logging.INFO)
    try:
        for msg in (
            "💡 Tip: For seamless cloud logging and experiment tracking, try litlogger",
            "GPU available: False, used: False",
            "TPU available: False, using: 0 TPU cores",
            "`Trainer.fit` stopped: `max_epochs=3` reached.",
        ):
            logger.info(msg)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old)
    assert seen == ["`Trainer.fit` stopped: `max_epochs=3` reached."]


@pytest.mark.parametrize("users", [None, "true"])
def test_mlflow_download_bars_are_off_unless_the_user_turns_them_on(
    users, store, tmp_path, monkeypatch, capsys
):
    monkeypatch.delenv("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", raising=False)
    if users is not None:
        monkeypatch.setenv("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", users)
    quiet_third_party()
    client = mlflow.MlflowClient(store)
    exp = client.create_experiment("bars", artifact_location=(tmp_path / "art").as_uri())
    run = client.create_run(exp).info.run_id
    (tmp_path / "a.txt").write_text("x")
    client.log_artifact(run, str(tmp_path / "a.txt"))
    capsys.readouterr()
    mlflow.artifacts.download_artifacts(
        run_id=run, artifact_path="a.txt", dst_path=str(tmp_path / "got"), tracking_uri=store
    )
    shown = "Downloading artifacts" in capsys.readouterr().err
    assert shown == (users == "true")


# plausibility of the predicted steady state


def _programmed(system: IFFL, x_pred: np.ndarray) -> Programmed:
    result = ProgramResult(np.array([2.0, 10.0]), x_pred, float(x_pred[3]), ["u1=high"])
    return Programmed(
        None,
        {},
        result,
        {"relift_gap": 1e-6, "u_star_outside_training_hull": 1.0},
        plausibility=system.plausibility(x_pred),
    )


def test_negative_predicted_state_is_flagged_in_programming_json():
    system = IFFL(x0=[0.0] * 5)
    assert system.nonnegative
    x_pred = np.array([1.0, -0.2, 0.5, 2.5, 0.1])
    report = programming_report(
        TargetState(3, "max", name="x3"), system.x0, _programmed(system, x_pred)
    )
    assert report["plausibility"] == {"negative": ["x1"], "out_of_bounds": []}


def test_state_bounds_flag_and_check():
    system = IFFL(state_bounds=[[0, 1], [None, None], [0, None], [0, 2], [0, 1]])
    flags = system.plausibility(np.array([1.5, -5.0, 3.0, 2.0, 0.5]))
    assert flags == {"negative": ["x1"], "out_of_bounds": ["x0"]}
    assert IFFL().plausibility(np.ones(5)) == {"negative": [], "out_of_bounds": []}
    with pytest.raises(ValueError, match="system.state_bounds"):
        IFFL(state_bounds=[[0, 1]])
    with pytest.raises(ValueError, match=r"system.state_bounds\[0\]"):
        IFFL(state_bounds=[[2, 1]] * 5)


def test_state_bounds_config_key():
    cfg = compose_config(["system.state_bounds=[[0,10],[0,null],[0,10],[0,10],[0,10]]"])
    assert validate(cfg).system.state_bounds[1, 1] == np.inf
    bad = compose_config(["system.state_bounds=[[0,1]]"])
    with pytest.raises(ConfigError, match="system.state_bounds"):
        validate(bad)


# the summary


def _verified() -> Verified:
    opt = TrueOptimum(
        np.array([2.373, 10.0]),
        np.ones(5),
        2.7602,
        np.zeros((1, 2)),
        np.zeros((1, 5)),
        np.ones(1, bool),
    )
    rand = SteadyStateResult(np.ones((1, 5)), np.ones(1, bool), np.ones(1, bool), 10)
    ok = np.ones(1, bool)
    return Verified(
        np.ones(5),
        2.7553,
        opt,
        False,
        0.00174,
        0.03,
        np.ones((1, 2)),
        np.ones((1, 5)),
        rand,
        ok,
        np.zeros(1),
    )


def test_summary_rows_say_what_the_run_found_and_how_to_open_it():
    system = IFFL(x0=[0.0] * 5)
    programmed = _programmed(system, np.array([1.0, -0.2, 0.5, 2.5, 0.1]))
    trust = Trust("unknown (one model)", ["u* lies outside the training inputs' hull"], {})
    rows = summary_lines(
        0.0446,
        programmed,
        _verified(),
        trust,
        run_id="abc123",
        run_name="iffl-deepkoopman-max-x3-s0",
        experiment_id="7",
        uri="sqlite:////tmp/h3/mlflow.db",
    )
    got = dict(rows)
    assert got["test error"].startswith("4.46%")
    assert got["regret"].startswith("0.174%") and "2.7602" in got["regret"]
    assert "predicted 2.5" in got["objective"] and "true 2.7553" in got["objective"]
    assert "on the bounds u1=high" in got["u*"] and "outside the training" in got["trust"]
    assert "relift gap 1e-06" in got["trust"]
    assert got["plausibility"] == "negative: x1"
    assert got["open"] == "mlflow ui --backend-store-uri sqlite:////tmp/h3/mlflow.db"
    assert got["url"] == (
        "http://127.0.0.1:5000/#/experiments/7/runs/abc123?workflowType=machine_learning"
    )
    text = summary_text(rows)
    assert 8 <= len(text.splitlines()) <= 12


def test_ui_links_of_a_tracking_server():
    command, url = ui_links("http://tracking-host:5000/", "3", "r1")
    assert command is None
    assert url == "http://tracking-host:5000/#/experiments/3/runs/r1?workflowType=machine_learning"


@pytest.mark.slow
def test_tiny_job_summary_and_progress(tiny, caplog):
    with caplog.at_level(logging.INFO):
        run_job(compose_config(tiny))
    messages = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("epoch 3/3") for m in messages)  # no terminal under pytest
    assert any(m.startswith("verify: true optimum") for m in messages)
    summary = next(m for m in messages if m.startswith("run summary"))
    assert 8 <= len(summary.splitlines()) <= 12
    run = mlflow.last_active_run()
    note = (
        mlflow.MlflowClient(tiny[1].split("=", 1)[1])
        .get_run(run.info.run_id)
        .data.tags["mlflow.note.content"]
    )
    assert "**regret**" in note and f"/runs/{run.info.run_id}" in note and "plausibility" in note


# what a run leaves in its working folder


@pytest.mark.parametrize(
    "path",
    [
        "mlflow.db",
        "mlflow.db.lock",
        "mlflow.db.leases/r.lock",
        "mlartifacts/0/x",
        "outputs/x",
        "multirun/x",
        "optuna.db",
    ],
)
def test_run_leftovers_are_ignored(path):
    out = subprocess.run(["git", "check-ignore", "-q", path], cwd=ROOT, check=False)
    assert out.returncode == 0, f"{path} is not in .gitignore"


def test_readme_names_the_run_leftovers():
    text = (ROOT / "README.md").read_text()
    line = next(ln for ln in text.splitlines() if "mlflow.db.lock" in ln)
    assert all(name in line for name in ("mlflow.db", "mlartifacts/", "outputs/"))


def test_a_new_experiment_opens_on_the_runs_table_in_the_mlflow_ui(store):
    """MLflow 3's UI shows an experiment without a kind as a GenAI one ("Send your first
    trace"); ssprog's experiments say they hold model-development runs."""
    exp_id = ensure_experiment(store, "kinds")
    tags = mlflow.MlflowClient(store).get_experiment(exp_id).tags
    assert tags.get("mlflow.experimentKind") == "custom_model_development"


def test_a_grid_of_steady_states_reports_how_far_it_is(monkeypatch, caplog):
    """The verification grid (one batched simulation) says how many inputs have settled."""
    from ssprog import simulate

    monkeypatch.setattr(simulate, "PROGRESS_EVERY_S", 0.0)
    system, x0 = IFFL(), np.zeros(5)
    u = np.random.default_rng(0).uniform(0, 10, size=(simulate.PROGRESS_MIN_INPUTS, 2))
    with caplog.at_level(logging.INFO, logger="ssprog.simulate"):
        simulate.simulate_to_steady_state(system, x0, u, max_time=60.0, chunk_steps=100)
    lines = [r.getMessage() for r in caplog.records if r.name == "ssprog.simulate"]
    assert lines and all(" of 256 inputs settled after " in ln for ln in lines)
    assert "of at most 60 time units" in lines[-1]
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="ssprog.simulate"):  # a few inputs: quiet
        simulate.simulate_to_steady_state(system, x0, u[:4], max_time=60.0)
    assert not [r for r in caplog.records if r.name == "ssprog.simulate"]
