"""Run leases: a running job holds its run, so ``resume=`` refuses a live run and accepts a
dead one (pid gone, or heartbeat older than the timeout); of two concurrent resumes one runs."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import mlflow
import pytest
from conftest import compose_config
from runstate import FAST, artifacts, only_run

from ssprog import lease as lease_module
from ssprog import resume
from ssprog.config.validate import ConfigError
from ssprog.lease import LEASE_TAG, RunLease, RunStillRunning
from ssprog.pipeline import run_job
from ssprog.tracking import ensure_experiment, tracked_run
from ssprog.training.lit_module import KoopmanLitModule

HOST = socket.gethostname()


def _lease_value(pid: int, host: str = HOST, age_s: float = 0.0) -> str:
    return json.dumps({"host": host, "pid": pid, "time": time.time() - age_s, "token": "x"})


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


@pytest.fixture
def exp(store):
    mlflow.set_tracking_uri(store)
    return ensure_experiment(store, "ssprog")


def _interrupted_run(store: str, exp: str, lease: str | None) -> str:
    """A run left RUNNING by a job that died, with the lease tag it left (if any)."""
    client = mlflow.MlflowClient(store)
    rid = client.create_run(exp).info.run_id
    if lease is not None:
        client.set_tag(rid, LEASE_TAG, lease)
    return rid


def test_a_running_job_holds_its_run_and_a_resume_is_refused(store, exp, tmp_path):
    client = mlflow.MlflowClient(store)
    with tracked_run(exp, run_name="job") as run:
        rid = run.info.run_id
        held = json.loads(client.get_run(rid).data.tags[LEASE_TAG])
        assert (held["host"], held["pid"]) == (HOST, os.getpid())
        lock = Path(store[len("sqlite:///") :] + ".leases") / f"{rid}.lock"
        assert json.loads(lock.read_text())["pid"] == os.getpid()
        msg = f"resume: run {rid} is still running (pid {os.getpid()} on host {HOST})"
        with pytest.raises(RunStillRunning) as err:  # the atomic check (the OS lock)
            RunLease.acquire(store, rid)
        assert str(err.value) == msg
        with pytest.raises(ConfigError) as err:  # the early check of `resume=` (the tag)
            resume.fetch(store, rid, {}, tmp_path / "resume")
        assert str(err.value) == msg
    assert client.get_run(rid).info.status == "FINISHED"
    assert LEASE_TAG not in client.get_run(rid).data.tags and not lock.exists()
    RunLease.acquire(store, rid).release()  # free again


def test_a_refused_resume_leaves_the_run_untouched(store, exp):
    rid = _interrupted_run(store, exp, None)
    other = RunLease.acquire(store, rid)  # another job holds the run
    try:
        before = mlflow.MlflowClient(store).get_run(rid)
        with (
            pytest.raises(RunStillRunning, match=f"^resume: run {rid} is still running"),
            tracked_run(exp, run_id=rid),
        ):
            pytest.fail("the body must not run")
        after = mlflow.MlflowClient(store).get_run(rid)
        assert after.info.status == before.info.status == "RUNNING"
        assert after.data.tags == before.data.tags
    finally:
        other.release()


@pytest.mark.parametrize(
    ("lease", "alive"),
    [
        (lambda: _lease_value(_dead_pid()), False),  # SIGKILLed on this host: pid gone
        (lambda: _lease_value(os.getpid(), age_s=1000), False),  # heartbeat too old
        (lambda: _lease_value(os.getpid(), host="elsewhere", age_s=1000), False),
        (lambda: _lease_value(os.getpid(), host="elsewhere"), True),  # fresh, another host
        (lambda: "not json", False),
    ],
    ids=["pid-gone", "stale-here", "stale-elsewhere", "fresh-elsewhere", "garbage"],
)
def test_resume_accepts_a_dead_lease_and_refuses_a_live_one(store, exp, lease, alive):
    rid = _interrupted_run(store, exp, lease())
    if alive:
        with pytest.raises(RunStillRunning) as err:
            RunLease.acquire(store, rid)
        assert str(err.value) == (
            f"resume: run {rid} is still running (pid {os.getpid()} on host elsewhere)"
        )
        assert lease_module.live_lease(store, rid) == f"pid {os.getpid()} on host elsewhere"
        return
    assert lease_module.live_lease(store, rid) is None
    with tracked_run(exp, run_id=rid) as run:  # taken over: the tag is now this job's
        tag = mlflow.MlflowClient(store).get_run(run.info.run_id).data.tags[LEASE_TAG]
        assert json.loads(tag)["pid"] == os.getpid()


def test_without_an_os_lock_the_heartbeat_tag_decides(store, exp, monkeypatch):
    """A tracking server has no lock file: the tag is claimed, then read back after a pause."""
    monkeypatch.setattr(lease_module, "_lock_file", lambda uri, run_id: None)
    monkeypatch.setattr(lease_module, "LEASE_SETTLE_S", 0.0)
    live = _interrupted_run(store, exp, _lease_value(os.getpid()))  # a live job here
    with pytest.raises(RunStillRunning, match=f"pid {os.getpid()} on host {HOST}"):
        RunLease.acquire(store, live)
    dead = _interrupted_run(store, exp, _lease_value(_dead_pid()))
    held = RunLease.acquire(store, dead)
    tag = json.loads(mlflow.MlflowClient(store).get_run(dead).data.tags[LEASE_TAG])
    assert tag["token"] == held.token  # claimed
    held.release()


def _ssprog(args: list[str], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "ssprog", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "SSPROG_TORCH_THREADS": "1"},
    )


def _wait_for(predicate, timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.5)


@pytest.mark.slow
def test_two_concurrent_resumes_of_one_run_exactly_one_proceeds(tiny, store, tmp_path, monkeypatch):
    def ctrl_c_at_epoch_2(self: KoopmanLitModule) -> None:
        if self.current_epoch == 2:
            raise KeyboardInterrupt

    # the resume that gets the run trains for as long as the test needs
    args = [*tiny, *FAST, "trainer.max_epochs=100000"]
    monkeypatch.setattr(KoopmanLitModule, "on_train_epoch_start", ctrl_c_at_epoch_2)
    sigint = signal.getsignal(signal.SIGINT)  # Lightning ignores SIGINT after a Ctrl-C
    try:
        with pytest.raises(KeyboardInterrupt):
            run_job(compose_config(args))
    finally:
        signal.signal(signal.SIGINT, sigint)
    monkeypatch.undo()
    rid = only_run(store).info.run_id
    assert "checkpoints/last.ckpt" in artifacts(store, rid)

    procs = [_ssprog([*args, f"resume={rid}"], tmp_path) for _ in range(2)]  # both at once
    try:
        _wait_for(lambda: any(p.poll() is not None for p in procs))
        ended = [p for p in procs if p.poll() is not None]
        assert len(ended) == 1, [p.communicate()[1][-2000:] for p in ended]
        (loser,) = ended
        (winner,) = [p for p in procs if p is not loser]
        err = loser.communicate()[1]
        assert loser.returncode == 2, err[-3000:]
        assert err.strip().splitlines()[-1] == (
            f"ssprog: error: resume: run {rid} is still running (pid {winner.pid} on host {HOST})"
        )
        client = mlflow.MlflowClient(store)
        _wait_for(lambda: LEASE_TAG in client.get_run(rid).data.tags)
        assert json.loads(client.get_run(rid).data.tags[LEASE_TAG])["pid"] == winner.pid
        assert client.get_run(rid).info.status == "RUNNING"
        winner.send_signal(signal.SIGTERM)  # the one that proceeded stops as a killed job does
        out = winner.communicate(timeout=300)[1]
        assert winner.returncode == 130, out[-3000:]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    run = client.get_run(rid)
    assert run.info.status == "KILLED" and LEASE_TAG not in run.data.tags
    assert run.data.tags["error"] == "interrupted: terminated by signal 15"
