"""Workers sharing one Optuna study: ``n_trials`` in all, no parameter set twice, one parent."""

from __future__ import annotations

import os
import subprocess
import sys

import optuna
import pytest
from sweep_helpers import FAST, runs_by_kind

from ssprog.sweeps.search import (
    SharedStudy,
    StudyFull,
    TrialSeeded,
    _sampler,
    _storage,
    _workers_lock,
)

# a worker whose first trial waits until the other worker is in a trial too: both run at once
WORKER = """
import os, sys, time
from pathlib import Path

import ssprog.pipeline as pipeline

barrier, real, first = Path({barrier!r}), pipeline.run_job, [True]


def run_job(cfg, **kwargs):
    if first[0]:
        first[0] = False
        (barrier / str(os.getpid())).touch()
        deadline = time.monotonic() + 300
        while len(list(barrier.iterdir())) < 2:
            if time.monotonic() > deadline:
                raise SystemExit("the other worker never started a trial")
            time.sleep(0.2)
    return real(cfg, **kwargs)


pipeline.run_job = run_job
from ssprog.sweeps import search

sys.argv = ["ssprog-search", *{args!r}]
search.main()
"""


@pytest.mark.slow
def test_two_concurrent_searches_share_one_study(tmp_path, store):
    url = f"sqlite:///{tmp_path / 'optuna.db'}"
    barrier = tmp_path / "barrier"
    barrier.mkdir()
    args = [
        "search=tiny",
        "search.n_trials=4",
        "search.prune_on=null",
        f"search.storage={url}",
        *FAST,
        f"tracking.tracking_uri={store}",
        "torch_threads=1",
    ]
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-c",
                WORKER.format(barrier=str(barrier), args=[*args, f"hydra.run.dir={tmp_path}/h{i}"]),
            ],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "SSPROG_TORCH_THREADS": "1"},
        )
        for i in range(2)
    ]
    try:
        outs = [p.communicate(timeout=900) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    codes = [p.returncode for p in procs]
    assert codes == [0, 0], "\n\n".join(f"worker {i}: {e[-2500:]}" for i, (_, e) in enumerate(outs))

    study = optuna.load_study(study_name="tiny", storage=url)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE] * 4
    params = [tuple(sorted(t.params.items())) for t in study.trials]
    assert len(set(params)) == 4, params  # no parameter set twice
    workers = {t.user_attrs["worker"] for t in study.trials}
    assert {w.rsplit(":", 1)[1] for w in workers} == {str(p.pid) for p in procs}

    (parent,), kids = runs_by_kind(store)  # one parent for both workers
    assert parent.info.status == "FINISHED"
    assert sorted(k.info.run_name for k in kids) == [f"trial-{i}" for i in range(4)]
    assert {k.info.status for k in kids} == {"FINISHED"}
    assert parent.data.tags["optuna.best_trial"] == str(study.best_trial.number)


def test_the_sampler_is_seeded_per_trial(tmp_path):
    """One worker: the same draws on every run; trial k draws with seed + k wherever it runs."""
    config = {"_target_": "optuna.samplers.TPESampler", "seed": 0}
    assert isinstance(_sampler(config), TrialSeeded)

    def draws(n: int) -> list[float]:
        study = optuna.create_study(sampler=_sampler(config))
        study.optimize(lambda t: t.suggest_float("x", 0, 1), n_trials=n)
        return [t.params["x"] for t in study.trials]

    first = draws(3)
    assert first == draws(3) and len(set(first)) == 3
    alone = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=2))
    alone.optimize(lambda t: t.suggest_float("x", 0, 1), n_trials=1)
    assert first[2] == alone.trials[0].params["x"]  # trial 2 drew with seed 0 + 2
    plain = {"_target_": "optuna.samplers.RandomSampler"}
    assert isinstance(_sampler(plain), optuna.samplers.RandomSampler)


def test_a_full_study_asks_no_new_trial_but_runs_a_queued_one(tmp_path):
    url = f"sqlite:///{tmp_path / 'optuna.db'}"
    storage = _storage(url)
    optuna.create_study(study_name="s", storage=storage)
    lock = _workers_lock(url)
    study = SharedStudy("s", storage, optuna.samplers.RandomSampler(0), None, 2, lock)
    running = study.ask()  # another worker's trial, still running
    study.tell(study.ask(), 1.0)
    with pytest.raises(StudyFull):  # 1 complete + 1 running = 2
        study.ask()
    study.enqueue_trial({"x": 0.5})
    queued = study.ask()
    assert queued.suggest_float("x", 0, 1) == 0.5
    study.tell(running, 2.0)
    study.tell(queued, 0.5)
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.COMPLETE] * 3
