"""The sqlite MLflow store: a kill while the first job creates it leaves no half-made store,
and a store that cannot be used (a folder, read-only, locked, damaged, foreign; a bad artifact
location) is refused in one line before anything is created (issue 18, items 3, 6, 8, 9)."""

from __future__ import annotations

import fcntl
import filecmp
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import mlflow
import pytest
from test_bad_input import PREFIX, ssprog_cli

import ssprog.pipeline as pipeline
import ssprog.store as store_mod
from ssprog.store import StoreError
from ssprog.tracking import ensure_experiment, tracked_run


def refused(overrides: list[str], monkeypatch, capsys, tmp_path) -> str:
    """The one error line of a CLI job that must stop before any stage ran."""
    stages = []
    monkeypatch.setattr(pipeline, "_run_stages", lambda *a, **k: stages.append(1))
    code, err = ssprog_cli(["experiment=tiny", *overrides], monkeypatch, capsys, tmp_path)
    assert code == 2 and len(err) == 1 and err[0].startswith(PREFIX), err
    assert stages == []
    return err[0][len(PREFIX) :]


def next_job_works(uri: str) -> None:
    """What ssprog.pipeline.run_job does with the store: it logs one FINISHED run."""
    exp_id = ensure_experiment(uri, "ssprog")
    mlflow.set_tracking_uri(uri)
    with tracked_run(exp_id, run_name="next") as run:
        mlflow.log_param("job", "next")
    got = mlflow.MlflowClient(uri).get_run(run.info.run_id)
    assert got.info.status == "FINISHED" and got.data.params == {"job": "next"}


# ---- item 3: a job killed while it creates the store --------------------------------------

# The first job in a folder, killed by a real signal it sends itself at a chosen point of
# store creation: the n-th SQL statement of MLflow's schema migration (of ~1700), or just
# before the finished store is moved into place. "bare" opens the store the way ssprog did
# before (MLflow migrating mlflow.db in place): the half-made store an older version left.
# Statement 40 falls between MLflow adding metrics.step (statement 22, committed at once) and
# recording that revision (57): in place, every later job failed with "duplicate column name:
# step" (measured with MLflow 3.18, as in issue 18).
_FIRST_JOB = textwrap.dedent(
    """
    import os, signal, sys, time
    import sqlalchemy
    uri, how, sig, at = sys.argv[1:]
    def die():
        os.kill(os.getpid(), getattr(signal, sig))
        time.sleep(60)  # a handler that does not end the process: the parent sees a timeout
    statements = [0]
    @sqlalchemy.event.listens_for(sqlalchemy.engine.Engine, "before_cursor_execute")
    def count(*args):
        statements[0] += 1
        if at.isdigit() and statements[0] == int(at):
            die()
    if how == "bare":
        import mlflow
        mlflow.MlflowClient(uri).search_experiments()
    else:
        import ssprog.store
        from ssprog.tracking import ensure_experiment
        if at == "replace":
            real = os.replace
            def replace(src, dst):
                die()
                real(src, dst)
            ssprog.store.os.replace = replace
        ensure_experiment(uri, "ssprog")
    print("finished")
    """
)


@pytest.mark.slow
@pytest.mark.parametrize(
    "how, sig, at",
    [
        ("ssprog", "SIGKILL", "40"),
        ("ssprog", "SIGTERM", "1200"),
        ("ssprog", "SIGKILL", "replace"),
        ("bare", "SIGKILL", "40"),
    ],
)
def test_a_job_killed_while_creating_the_store_does_not_break_the_next(tmp_path, how, sig, at):
    db = tmp_path / "mlflow.db"
    uri = f"sqlite:///{db}"
    first = subprocess.run(
        [sys.executable, "-c", _FIRST_JOB, uri, how, sig, at],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert first.returncode == -getattr(signal, sig), (first.returncode, first.stderr[-2000:])
    if how == "ssprog":  # killed before the store was whole: there is none yet
        assert not db.exists()
    else:  # an older ssprog left it half-migrated
        assert db.stat().st_size > 0
    next_job_works(uri)
    assert not [*tmp_path.glob("mlflow.db.tmp-*"), *tmp_path.glob("mlflow.db-journal")]


def test_an_interrupted_build_leaves_no_store_and_no_temporary_file(tmp_path, monkeypatch):
    """Ctrl-C (or SIGTERM under a handler) half-way through the build: nothing is left."""

    def half_build(tmp: Path) -> None:
        tmp.write_bytes(b"SQLite format 3\x00 half of a store")
        raise KeyboardInterrupt

    monkeypatch.setattr(store_mod, "_build", half_build)
    with pytest.raises(KeyboardInterrupt):
        ensure_experiment(f"sqlite:///{tmp_path / 'mlflow.db'}", "ssprog")
    assert [p.name for p in tmp_path.iterdir()] == ["mlflow.db.lock"]


def _sqlite(path: Path, *sql: str) -> Path:
    con = sqlite3.connect(path)
    for statement in sql:
        con.execute(statement)
    con.commit()
    con.close()
    return path


def test_a_store_holding_nothing_is_told_apart_from_one_in_use(tmp_path, store):
    """Half-made (no experiment, no run: rebuilt) vs in use (left to MLflow)."""
    check = store_mod._check_existing
    half = _sqlite(
        tmp_path / "half.db",
        "CREATE TABLE alembic_version (version_num VARCHAR(32))",
        "INSERT INTO alembic_version VALUES ('0584bdc529eb')",
        "CREATE TABLE experiments (experiment_id INTEGER)",
        "CREATE TABLE runs (run_uuid VARCHAR(32))",
    )
    assert check(half) == "half-made"
    assert check(_sqlite(tmp_path / "blank.db", "PRAGMA user_version = 1")) == "half-made"
    assert check(Path(store[len("sqlite:///") :])) == "ok"  # the migrated empty store


# ---- item 6: folders that are not writable, a folder as the store, a lock held -------------


def test_a_store_path_that_is_a_folder_fails_at_once(tmp_path, monkeypatch, capsys):
    (tmp_path / "db").mkdir()
    line = refused(
        [f"tracking.tracking_uri=sqlite:///{tmp_path / 'db'}"], monkeypatch, capsys, tmp_path
    )
    assert line == f"tracking.tracking_uri: {tmp_path / 'db'} is a folder, not an sqlite store file"


def _deny_writes_to(monkeypatch, folder: Path) -> None:
    """What os.access says for a read-only folder to a user other than root."""
    real = os.access

    def access(path, mode, *args, **kwargs):
        if Path(path) == folder and mode & os.W_OK:
            return False
        return real(path, mode, *args, **kwargs)

    monkeypatch.setattr(store_mod.os, "access", access)


def test_a_read_only_folder_is_refused_naming_it(tmp_path, monkeypatch, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    _deny_writes_to(monkeypatch, folder)
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    line = refused([f"tracking.tracking_uri={uri}"], monkeypatch, capsys, tmp_path)
    assert line == (
        f"tracking.tracking_uri: cannot create MLflow store {folder / 'mlflow.db'}: "
        f"folder {folder} is not writable"
    )
    assert list(folder.iterdir()) == []


def test_an_existing_store_in_a_read_only_folder_is_refused(tmp_path, store, monkeypatch):
    _deny_writes_to(monkeypatch, tmp_path)
    with pytest.raises(StoreError, match=f"folder {tmp_path} is read-only"):
        ensure_experiment(store, "ssprog")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_really_read_only_folder_is_refused(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(StoreError, match=f"folder {folder} is not writable"):
            ensure_experiment(f"sqlite:///{folder / 'mlflow.db'}", "ssprog")
    finally:
        folder.chmod(0o755)


def test_a_lock_that_is_never_released_times_out_naming_it(tmp_path, monkeypatch):
    """The hang of a read-only folder (or a lock file nobody can take): an error, not forever."""
    db = tmp_path / "mlflow.db"
    fd = os.open(f"{db}.lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # held by "another job" that never finishes
    monkeypatch.setattr(store_mod, "LOCK_TIMEOUT_S", 0.2)
    try:
        with pytest.raises(StoreError) as err:
            ensure_experiment(f"sqlite:///{db}", "ssprog")
    finally:
        os.close(fd)
    assert str(err.value).startswith(
        f"tracking.tracking_uri: gave up after 0.2 s waiting for the lock {db}.lock"
    )
    assert not db.exists()


# ---- item 8: an artifact location under a regular file -------------------------------------


@pytest.mark.parametrize(
    "form, where",
    [("file://{}/a-file/arts", "store"), ("{}/a-file/arts", "new"), ("{}/a-file", "store")],
)
def test_a_bad_artifact_location_is_refused_before_anything_exists(
    form, where, tiny, monkeypatch, capsys, tmp_path, _empty_store_db
):
    (tmp_path / "a-file").write_text("a file where a folder should be")
    location = form.format(tmp_path)
    new = tmp_path / "new" / "mlflow.db"
    uri = tiny[1] if where == "store" else f"tracking.tracking_uri=sqlite:///{new}"
    line = refused([uri, f"tracking.artifact_location={location}"], monkeypatch, capsys, tmp_path)
    assert line == (
        f"tracking.artifact_location: cannot keep artifacts in {location!r}: "
        f"{tmp_path / 'a-file'} is a file, not a folder"
    )
    assert filecmp.cmp(tmp_path / "mlflow.db", _empty_store_db, shallow=False)  # no experiment
    assert not (tmp_path / "new").exists()  # no store


def test_an_experiment_left_with_a_bad_artifact_location_is_named(tmp_path, store):
    (tmp_path / "a-file").write_text("x")
    bad = (tmp_path / "a-file" / "arts").as_uri()
    mlflow.MlflowClient(store).create_experiment("ssprog", artifact_location=bad)
    with pytest.raises(StoreError) as err:
        ensure_experiment(store, "ssprog")
    assert str(err.value) == (
        f"tracking.experiment_name: experiment 'ssprog' keeps its artifacts in {bad!r}, where "
        f"none can be written ({tmp_path / 'a-file'} is a file, not a folder); "
        "use another tracking.experiment_name"
    )
    assert ensure_experiment(store, "other")  # the store itself is fine


# ---- item 9: damaged, foreign and non-sqlite files -----------------------------------------


def _damage(db: Path, offset: int, data: bytes) -> None:
    """Overwrite bytes of the ``experiments`` table's root page."""
    con = sqlite3.connect(db)
    page_size = con.execute("PRAGMA page_size").fetchone()[0]
    (root,) = con.execute("SELECT rootpage FROM sqlite_master WHERE name='experiments'").fetchone()
    con.close()
    with open(db, "r+b") as fh:
        fh.seek((root - 1) * page_size + offset)
        fh.write(data)


@pytest.mark.parametrize(
    "offset, data, says",
    [
        (1, b"\xff\xff", "Page {}: free space corruption"),  # reported by quick_check
        (0, b"\x00", "database disk image is malformed"),  # raised by it
    ],
)
def test_a_damaged_store_is_refused_and_left_as_it_was(
    offset, data, says, tiny, store, monkeypatch, capsys, tmp_path
):
    db = tmp_path / "mlflow.db"
    _damage(db, offset, data)
    damaged = db.read_bytes()
    line = refused(tiny, monkeypatch, capsys, tmp_path)
    assert line.startswith(
        f"tracking.tracking_uri: MLflow store {db} is damaged (sqlite quick_check: "
    )
    assert says.split("{}")[-1] in line and line.endswith(
        "restore it from a backup or use a new file"
    )
    assert db.read_bytes() == damaged


@pytest.mark.parametrize(
    "content, message",
    [
        ("foreign", "{} is an sqlite database but not an MLflow store"),
        ("text", "{} is not an sqlite database; use another file"),
    ],
)
def test_a_file_that_is_no_mlflow_store_is_refused_and_left_as_it_was(content, message, tmp_path):
    db = tmp_path / "mlflow.db"
    if content == "foreign":
        _sqlite(db, "CREATE TABLE notes (body TEXT)", "INSERT INTO notes VALUES ('mine')")
    else:
        db.write_text("not a database at all\n" * 100)
    before = db.read_bytes()
    with pytest.raises(StoreError) as err:
        ensure_experiment(f"sqlite:///{db}", "ssprog")
    assert str(err.value).startswith("tracking.tracking_uri: " + message.format(db))
    assert db.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mlflow.db"]
