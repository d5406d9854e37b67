"""The local sqlite MLflow store: built atomically, checked before use, never left half-made.

A store that does not exist yet is migrated by MLflow under a temporary name in its folder
(``mlflow.db.tmp-<pid>``) and moved into place only when complete, under a file lock with a
timeout; a kill at any point leaves either no store or a whole one. An existing store is checked
(writable, sqlite ``PRAGMA quick_check``, an MLflow schema) before MLflow opens it; one left
half-made by an older ssprog (no experiment, no run in it) is rebuilt. Every refusal is a
one-line `StoreError` naming the path (the CLI prints it as ``ssprog: error: ...``, exit 2).
"""

from __future__ import annotations

import logging
import os
import sqlite3
from pathlib import Path
from urllib.parse import urlparse
from urllib.request import url2pathname

from filelock import FileLock, Timeout

log = logging.getLogger("ssprog")

#: seconds a job waits for another one creating the store (MLflow's migration takes seconds)
LOCK_TIMEOUT_S = 120.0
#: seconds sqlite waits for a store another process is writing to
BUSY_TIMEOUT_S = 30.0
#: tables that hold what a store keeps; a store with rows in none of them holds nothing
_CONTENT_TABLES = ("experiments", "runs", "registered_models")


class StoreError(ConnectionError):
    """A tracking store or artifact location that cannot be used, said in one line."""


def _first_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists."""
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _unwritable(path: Path) -> str | None:
    """Why no file or folder can be made at ``path`` (None: it can)."""
    probe = _first_existing(path)
    if not probe.is_dir():
        return f"{probe} is a file, not a folder"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"folder {probe} is not writable"
    return None


def _local_path(location: str) -> Path | None:
    """The local folder an artifact location names; None for a remote one (s3://, ...)."""
    parsed = urlparse(location)
    if parsed.scheme == "file":
        return Path(url2pathname(parsed.path))
    if parsed.scheme == "":
        return Path(location).absolute()
    return None


def artifact_location_problem(location: str | None) -> str | None:
    """Why artifacts cannot be written under ``location`` (None: they can, or it is remote)."""
    path = _local_path(location) if location else None
    if path is None:
        return None
    if path.exists() and not path.is_dir():
        return f"{path} is a file, not a folder"
    return _unwritable(path)


def check_artifact_location(location: str | None) -> None:
    """Refuse an artifact location under a regular file or in a read-only folder."""
    problem = artifact_location_problem(location)
    if problem:
        raise StoreError(
            f"tracking.artifact_location: cannot keep artifacts in {location!r}: {problem}"
        )


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (None for other stores)."""
    return Path(uri[len("sqlite:///") :]) if uri.startswith("sqlite:///") else None


def check_sqlite_path(db: Path) -> None:
    """Refuse at once (stat calls only) a store path that is a folder, one in a folder that
    cannot be made, or one that cannot be written (a job writes its run)."""
    if db.is_dir():
        raise StoreError(f"tracking.tracking_uri: {db} is a folder, not an sqlite store file")
    problem = None if db.exists() else _unwritable(db.parent)
    if problem:
        raise StoreError(f"tracking.tracking_uri: cannot create MLflow store {db}: {problem}")
    if db.exists():
        rw, wx = os.R_OK | os.W_OK, os.W_OK | os.X_OK  # sqlite writes a journal beside it
        for path, mode, what in ((db, rw, str(db)), (db.parent, wx, f"folder {db.parent}")):
            if not os.access(path, mode):
                raise StoreError(
                    f"tracking.tracking_uri: MLflow store {db} cannot be written: {what} is "
                    "read-only"
                )


def prepare_sqlite_store(db: Path) -> None:
    """Make ``db`` a whole, usable MLflow store: create it atomically if it does not exist
    (or is empty, or was left half-made), refuse it in one line if it cannot be used."""
    check_sqlite_path(db)
    if db.is_file() and db.stat().st_size > 0 and _check_existing(db) == "ok":
        return  # the common case: no lock
    problem = _unwritable(db.parent)
    if problem:
        raise StoreError(f"tracking.tracking_uri: cannot create MLflow store {db}: {problem}")
    db.parent.mkdir(parents=True, exist_ok=True)
    lock = f"{db}.lock"
    try:
        with FileLock(lock, timeout=LOCK_TIMEOUT_S):
            _create_under_lock(db)
    except Timeout:
        raise StoreError(
            f"tracking.tracking_uri: gave up after {LOCK_TIMEOUT_S:g} s waiting for the lock "
            f"{lock} (another job creating the store?); if no job runs there, delete {lock}"
        ) from None


def _create_under_lock(db: Path) -> None:
    for stale in db.parent.glob(f"{db.name}.tmp-*"):  # left by a killed creator
        stale.unlink(missing_ok=True)
    if db.is_file() and db.stat().st_size > 0:
        state = _check_existing(db)  # again: another job may have built it meanwhile
        if state == "ok":
            return
        log.warning("%s was left half-made (no experiment or run in it); rebuilding it", db)
    tmp = db.with_name(f"{db.name}.tmp-{os.getpid()}")
    try:
        _build(tmp)
        for journal in ("-journal", "-wal", "-shm"):  # of the file replaced: never to replay
            db.with_name(db.name + journal).unlink(missing_ok=True)
        os.replace(tmp, db)
    finally:
        for leftover in (tmp, tmp.with_name(f"{tmp.name}-journal")):
            leftover.unlink(missing_ok=True)


def _build(tmp: Path) -> None:
    """Let MLflow create and migrate a store at ``tmp``, then close every connection to it."""
    import mlflow
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

    uri = f"sqlite:///{tmp}"
    try:
        mlflow.MlflowClient(tracking_uri=uri).search_experiments()
    finally:
        engine = getattr(SqlAlchemyStore, "_engine_map", {}).pop(uri, None)
        if engine is not None:
            engine.dispose()


def _check_existing(db: Path) -> str:
    """Classify an existing store file: "ok" (in use), "half-made" (holds nothing: rebuilt);
    raise `StoreError` for a damaged, foreign or unreadable one. Reads only (sqlite itself may
    roll back a journal left by a killed writer)."""
    try:
        con = sqlite3.connect(db, timeout=BUSY_TIMEOUT_S, isolation_level=None)
    except sqlite3.Error as err:
        raise StoreError(f"tracking.tracking_uri: cannot open MLflow store {db}: {err}") from err
    try:
        try:
            found = [row[0] for row in con.execute("PRAGMA quick_check")]
        except sqlite3.OperationalError:
            raise  # locked, unreadable: not damage
        except sqlite3.DatabaseError as err:
            if "not a database" in str(err):
                raise StoreError(
                    f"tracking.tracking_uri: {db} is not an sqlite database; use another file"
                ) from err
            found = [str(err)]
        if found != ["ok"]:
            what = " ".join(" ".join(found[:3]).split())[:300]
            raise StoreError(
                f"tracking.tracking_uri: MLflow store {db} is damaged (sqlite quick_check: "
                f"{what}); restore it from a backup or use a new file"
            )
        tables = {
            row[0] for row in con.execute("SELECT name FROM sqlite_master WHERE type='table'")
        }
        if not tables:
            return "half-made"  # an empty sqlite file: nothing in it yet
        if not {"alembic_version", "experiments"} & tables:
            raise StoreError(
                f"tracking.tracking_uri: {db} is an sqlite database but not an MLflow store "
                "(no alembic_version or experiments table); use another file"
            )
        for table in _CONTENT_TABLES:
            if table in tables and con.execute(f"SELECT 1 FROM {table} LIMIT 1").fetchone():
                return "ok"  # a store with content (MLflow itself checks its schema version)
        return "half-made"
    except sqlite3.OperationalError as err:  # locked past the timeout, unreadable, ...
        raise StoreError(f"tracking.tracking_uri: cannot read MLflow store {db}: {err}") from err
    finally:
        con.close()
