"""MLflow tracking at the edge: store resolution, experiment creation, run lifecycle."""

from __future__ import annotations

import contextlib
import logging
import os
import re
import signal
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import mlflow
import torch
from mlflow.tracking import MlflowClient
from omegaconf import OmegaConf

from ssprog.lease import RunLease
from ssprog.seeding import seed_everything
from ssprog.store import (
    StoreError,
    artifact_location_problem,
    check_artifact_location,
    check_sqlite_path,
    prepare_sqlite_store,
    sqlite_path,
)

_DEFAULT_THREADS = torch.get_num_threads()  # restored for jobs with torch_threads=null
_log = logging.getLogger("ssprog")


def reset_global_state(seed: int, threads: int | None) -> None:
    """Per-job reset, needed when a launcher reuses worker processes: seeds, torch threads
    (no leak from the previous job), deterministic kernels, any MLflow run left open."""
    seed_everything(seed)
    torch.set_num_threads(threads or _DEFAULT_THREADS)
    # with several threads some CPU kernels sum in a varying order (seen with the promoter's
    # steady-state term in the plain loop: the same job gave another model each run);
    # deterministic kernels repeat (one thread: the same numbers as without)
    torch.use_deterministic_algorithms(True, warn_only=True)
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # CUDA's condition for it
    while mlflow.active_run() is not None:
        mlflow.end_run("KILLED")


def lightning_logger(experiment_name: str, uri: str, run_id: str) -> Any:
    """Lightning's MLflow logger writing into the job's run (never its default file store).
    It leaves the run's status alone: Lightning's own logger marks the run FINISHED when
    training ends, while the job still programs, verifies (and trains other members)."""
    from lightning.pytorch.loggers import MLFlowLogger

    class JobRunLogger(MLFlowLogger):
        def finalize(self, status: str = "success") -> None:
            """Nothing to end: `tracked_run` ends the run when the job does."""

    return JobRunLogger(experiment_name=experiment_name, tracking_uri=uri, run_id=run_id)


class Terminated(KeyboardInterrupt):
    """SIGTERM from a scheduler, handled like Ctrl-C."""


def resolve_tracking_uri(uri: str | None) -> str:
    """Config value, else $MLFLOW_TRACKING_URI, else sqlite:///<cwd>/mlflow.db (absolute)."""
    uri = uri or os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{Path.cwd() / 'mlflow.db'}"
    if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
        rel = uri[len("sqlite:///") :]
        uri = f"sqlite:///{Path(rel).resolve()}"
    if "://" not in uri:
        raise ValueError(
            f"tracking.tracking_uri: {uri!r} is not a URI (use sqlite:///ABS/PATH/mlflow.db "
            "or http://host:port; MLflow no longer accepts a file store)"
        )
    return uri


def default_artifact_location(uri: str) -> str | None:
    """For a sqlite store: ``mlartifacts/`` beside the database file; servers choose their own."""
    if uri.startswith("sqlite:///"):
        return (Path(uri[len("sqlite:///") :]).parent / "mlartifacts").resolve().as_uri()
    return None


def ensure_experiment(uri: str, name: str, artifact_location: str | None = None) -> str:
    """Create the store and the experiment if needed (before any job starts); return its id.

    Before anything is created the artifact location is checked; a sqlite store is then
    created atomically under a file lock with a timeout (MLflow's schema migration breaks
    when several processes run it at once, tests/test_store_race.py, and leaves a half-made
    store when killed, tests/test_store_integrity.py) or checked (`ssprog.store`). Raises
    `ConnectionError` (`StoreError`) in one line naming the URI or path when the store or the
    artifact location cannot be used.
    """
    db = sqlite_path(uri)
    if db is not None:
        check_sqlite_path(db)  # first: the default artifact location is beside it
    check_artifact_location(artifact_location or default_artifact_location(uri))
    if db is not None:
        prepare_sqlite_store(db)
    return _ensure_experiment(uri, name, artifact_location)


@contextlib.contextmanager
def env_defaults(values: Mapping[str, str]) -> Iterator[None]:
    """Set environment variables that are unset, for the duration of the block only."""
    added = [k for k in values if k not in os.environ]
    os.environ.update({k: values[k] for k in added})
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


#: the experiment's kind for MLflow 3's UI (model development, not GenAI); MLflow 3.18 still
#: opens an experiment on its GenAI page unless the address says ``?workflowType=machine_learning``
#: (`ssprog.recorder.UI_VIEW`)
EXPERIMENT_TAGS = {"mlflow.experimentKind": "custom_model_development"}


def _ensure_experiment(uri: str, name: str, artifact_location: str | None) -> str:
    # fail fast when a server is unreachable: no retries for this first request only (the
    # job's own requests keep MLflow's retries, so an overnight sweep survives a blip)
    fast = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "0", "MLFLOW_HTTP_REQUEST_TIMEOUT": "10"}
    with env_defaults(fast if uri.startswith(("http://", "https://")) else {}):
        return _get_or_create_experiment(uri, name, artifact_location)


def _get_or_create_experiment(uri: str, name: str, artifact_location: str | None) -> str:
    try:
        client = MlflowClient(tracking_uri=uri)  # opens (creates) a sqlite store at once
        exp = client.get_experiment_by_name(name)
        if exp is not None:
            problem = artifact_location_problem(exp.artifact_location)
            if problem:  # made by an older ssprog: every job in it would fail
                raise StoreError(
                    f"tracking.experiment_name: experiment {name!r} keeps its artifacts in "
                    f"{exp.artifact_location!r}, where none can be written ({problem}); "
                    "use another tracking.experiment_name"
                )
            return exp.experiment_id
        loc = artifact_location or default_artifact_location(uri)
        try:
            return client.create_experiment(name, artifact_location=loc, tags=EXPERIMENT_TAGS)
        except mlflow.exceptions.MlflowException:
            exp = client.get_experiment_by_name(name)  # created concurrently
            if exp is None:
                raise
            return exp.experiment_id
    except StoreError:
        raise
    except mlflow.exceptions.MlflowException as err:
        raise ConnectionError(
            f"tracking.tracking_uri: cannot use MLflow store {uri!r}: {str(err).splitlines()[0]}"
        ) from err
    except Exception as err:  # connection refused, bad path, ...
        raise ConnectionError(
            f"tracking.tracking_uri: cannot reach MLflow store {uri!r}: "
            f"{type(err).__name__}: {str(err).splitlines()[0]}"
        ) from err


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping -> {"a.b.c": value}."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


_CREDENTIALS = re.compile(r"(\b[a-zA-Z][a-zA-Z0-9+.-]*://)[^/@\s]+@")


def redact_credentials(text: str) -> str:
    """``scheme://user:password@host`` -> ``scheme://***@host`` (params and logged configs
    never carry a tracking server's credentials)."""
    return _CREDENTIALS.sub(r"\1***@", text)


def unique_run_name(uri: str, experiment_id: str, base: str) -> str:
    """``base``, or ``base-2``, ``base-3``, ... if the experiment has runs of that name."""
    client = MlflowClient(tracking_uri=uri)
    taken = {
        r.info.run_name
        for r in client.search_runs(
            [experiment_id], f"tags.mlflow.runName LIKE '{base}%'", max_results=50000
        )
    }
    if base not in taken:
        return base
    k = 2
    while f"{base}-{k}" in taken:
        k += 1
    return f"{base}-{k}"


def job_params(cfg: Any) -> dict[str, str]:
    """The params a job logs: its resolved config flattened to "a.b.c" keys (without
    ``resume``), values as strings cut to MLflow's 6000 characters, credentials in URIs
    redacted."""
    container = OmegaConf.to_container(cfg, resolve=True)
    return {
        k: redact_credentials(str(val))[:6000]
        for k, val in flatten(container).items()
        if k != "resume"
    }


#: packages whose code a SIGTERM must not interrupt (a store transaction would keep its lock)
STORE_PACKAGES = ("sqlalchemy", "sqlite3", "mlflow.store", "mlflow.tracking")
REDELIVER_S = 0.05  # a deferred SIGTERM is delivered again after this many seconds


def in_store_call(frame: Any) -> bool:
    """Whether ``frame`` or a caller of it runs code of `STORE_PACKAGES`."""
    while frame is not None:
        name = frame.f_globals.get("__name__", "")
        if any(name == p or name.startswith(p + ".") for p in STORE_PACKAGES):
            return True
        frame = frame.f_back
    return False


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM raises `Terminated` (a KeyboardInterrupt) in the main thread while the block runs,
    once the thread is outside the tracking store's code (`in_store_call`)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    main, lock, state = threading.main_thread().ident, threading.Lock(), {"active": True}

    def redeliver(signum: int) -> None:
        with lock:  # never after the block has ended (a stray SIGTERM would kill the cleanup)
            if state["active"]:
                signal.pthread_kill(main, signum)

    def handler(signum, frame):
        if in_store_call(frame):  # not inside a store write: that would leave its lock held
            threading.Timer(REDELIVER_S, redeliver, (signum,)).start()
            return
        raise Terminated(f"terminated by signal {signum}")

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        with lock:
            state["active"] = False
        signal.signal(signal.SIGTERM, old)


# ---- run leases: a running job holds its run, so `resume=` refuses a live one -----------------


def _retire_error_tags(run: mlflow.ActiveRun) -> None:
    """Move ``error`` / ``error_type`` of a continued run to ``previous_error`` / ..."""
    client = MlflowClient()
    tags = client.get_run(run.info.run_id).data.tags
    for key in ("error", "error_type"):
        if key in tags:
            client.set_tag(run.info.run_id, f"previous_{key}", tags[key])
            client.delete_tag(run.info.run_id, key)


@contextlib.contextmanager
def tracked_run(
    experiment_id: str,
    run_name: str | None = None,
    run_id: str | None = None,
    parent_run_id: str | None = None,
    tags: Mapping[str, str] | None = None,
) -> Iterator[mlflow.ActiveRun]:
    """An MLflow run that ends FINISHED, FAILED (error text in tags) or KILLED (Ctrl-C /
    SIGTERM); never left RUNNING by a live process. ``run_id`` continues an existing run,
    refused with `RunStillRunning` (before the run is touched) while another job holds it.
    The job holds the run's `RunLease` until the run has ended."""
    while mlflow.active_run() is not None:  # a reused worker process may hold a stale run
        mlflow.end_run("KILLED")
    uri = mlflow.get_tracking_uri()
    lease = RunLease.acquire(uri, run_id) if run_id else None
    all_tags = dict(tags or {})
    if parent_run_id:
        all_tags["mlflow.parentRunId"] = parent_run_id
    try:
        run = mlflow.start_run(
            run_id=run_id,
            experiment_id=None if run_id else experiment_id,
            run_name=None if run_id else run_name,
            tags=all_tags,
        )
        if lease is None:  # a new run: its id is nobody else's
            lease = RunLease.acquire(uri, run.info.run_id, existing=False)
    except BaseException:
        if lease is not None:
            lease.release()
        raise
    try:
        if run_id:  # continued: the error that stopped it before is history, not its state
            _retire_error_tags(run)
        with _sigterm_as_interrupt():
            lease.start()  # the tag appears once SIGTERM is handled
            yield run
    except KeyboardInterrupt as err:
        mlflow.set_tag("error", f"interrupted: {err or 'KeyboardInterrupt'}")
        mlflow.end_run("KILLED")
        raise
    except BaseException as err:
        mlflow.set_tags(
            {"error": f"{type(err).__name__}: {err}"[:5000], "error_type": type(err).__name__}
        )
        mlflow.end_run("FAILED")
        raise
    else:
        mlflow.end_run("FINISHED")
    finally:
        lease.release()  # after the run has ended: a resume never sees it RUNNING and free
