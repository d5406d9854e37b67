"""Optuna search: every trial a child run, resume after an interruption, pruning."""

from __future__ import annotations

import signal

import mlflow
import optuna
import optuna_integration
import pytest
from conftest import compose_config
from optuna.trial import TrialState
from sweep_helpers import FAST, runs_by_kind

from ssprog.config.validate import ConfigError
from ssprog.sweeps.search import run_search, suggest


class _CtrlC(optuna_integration.PyTorchLightningPruningCallback):
    """Presses Ctrl-C during the training of trial 1."""

    def on_train_epoch_end(self, trainer, pl_module):
        if self._trial.number == 1:
            raise KeyboardInterrupt


def _search(tmp_path, store, *extra):
    overrides = [*FAST, f"tracking.tracking_uri={store}", "torch_threads=1"]
    search = compose_config(
        ["search=tiny", f"search.storage=sqlite:///{tmp_path / 'optuna.db'}", *extra]
    ).search
    return search, overrides


@pytest.mark.slow
def test_search_resumes_after_ctrl_c_and_agrees_with_mlflow_on_the_best_trial(
    tmp_path, store, monkeypatch
):
    search, overrides = _search(tmp_path, store, "search.n_trials=2", "search.prune_on=null")
    search.prune_on = "val_multistep_rel_err"  # the callback that interrupts
    sigint = signal.getsignal(signal.SIGINT)  # Lightning ignores SIGINT after a Ctrl-C
    monkeypatch.setattr(optuna_integration, "PyTorchLightningPruningCallback", _CtrlC)
    try:
        with pytest.raises(KeyboardInterrupt):
            run_search(search, overrides, compose_config)
    finally:
        signal.signal(signal.SIGINT, sigint)
    (parent,), kids = runs_by_kind(store)
    assert parent.info.status == "KILLED"
    assert sorted((k.info.run_name, k.info.status) for k in kids) == [
        ("trial-0", "FINISHED"),
        ("trial-1", "KILLED"),
    ]

    monkeypatch.undo()
    search.prune_on = None
    study = run_search(search, overrides, compose_config)  # the same command again
    states = [t.state for t in study.trials]
    assert states == [TrialState.COMPLETE, TrialState.FAIL, TrialState.COMPLETE]
    assert study.trials[2].params == study.trials[1].params  # the interrupted trial, rerun
    (parent,), kids = runs_by_kind(store)  # one parent across both runs
    assert parent.info.status == "FINISHED" and len(kids) == 3
    best = study.best_trial
    assert parent.data.tags["optuna.best_trial"] == str(best.number)
    assert parent.data.tags["best_run_id"] == best.user_attrs["mlflow_run_id"]  # from MLflow
    best_run = mlflow.MlflowClient(store).get_run(best.user_attrs["mlflow_run_id"])
    assert best_run.data.metrics["val_final_multistep_rel_err"] == best.value
    assert best_run.data.tags["optuna.trial"] == str(best.number)


@pytest.mark.slow
def test_a_bad_trial_is_pruned_and_its_run_ends_killed(tmp_path, store):
    search, overrides = _search(
        tmp_path,
        store,
        "search.n_trials=1",
        "+search.pruner.upper=0.0",
        "search.pruner._target_=optuna.pruners.ThresholdPruner",
        "~search.pruner.n_startup_trials",
        "~search.pruner.n_warmup_steps",
    )
    study = run_search(search, overrides, compose_config)
    (trial,) = study.trials
    assert trial.state == TrialState.PRUNED and list(trial.intermediate_values) == [0]
    _, (kid,) = runs_by_kind(store)
    assert kid.info.status == "KILLED" and kid.data.tags["optuna.state"] == "PRUNED"


def test_search_space_errors_name_the_key():
    trial = optuna.create_study().ask()
    space = compose_config(["search=tiny"]).search.space
    space["optimizer.lr"].low = 0.5  # above high
    with pytest.raises(ConfigError, match=r"^search\.space\.optimizer\.lr: needs low < high"):
        suggest(trial, space)
