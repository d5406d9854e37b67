"""A running job's lease on its MLflow run: an OS lock beside a sqlite store and a heartbeat
tag, so that ``resume=`` refuses a run whose job is alive and accepts a dead one."""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mlflow.tracking import MlflowClient

from ssprog.config.validate import ConfigError
from ssprog.store import sqlite_path as _sqlite_path

_log = logging.getLogger("ssprog")

try:
    import fcntl
except ImportError:  # Windows: a lease is the heartbeat tag alone
    fcntl = None  # type: ignore[assignment]


LEASE_TAG = "ssprog.lease"  # {"host", "pid", "time", "token"} of the job that runs the run
LEASE_HEARTBEAT_S = 30.0  # how often a running job refreshes the tag
LEASE_TIMEOUT_S = 120.0  # a tag not refreshed for this long belongs to a dead job
LEASE_SETTLE_S = 2.0  # without an OS lock (tracking server): wait, then check the tag is ours


class RunStillRunning(ConfigError):
    """``resume`` of a run whose job is alive (it holds the run's lease)."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def _read_holder(text: str | None) -> dict[str, Any] | None:
    try:
        holder = json.loads(text or "")
    except ValueError:
        return None
    return holder if isinstance(holder, dict) and {"host", "pid", "time"} <= set(holder) else None


def _describe(holder: Mapping[str, Any] | None) -> str:
    if holder is None:
        return "held by another process"
    return f"pid {holder['pid']} on host {holder['host']}"


def _lease_alive(holder: Mapping[str, Any], os_lock_is_ours: bool) -> bool:
    """Alive: refreshed within `LEASE_TIMEOUT_S` and, on this host, a live pid that is not
    shut out of the OS lock we hold."""
    if time.time() - float(holder["time"]) > LEASE_TIMEOUT_S:
        return False
    if holder["host"] == socket.gethostname():
        return not os_lock_is_ours and _pid_alive(int(holder["pid"]))
    return True  # another host: only its heartbeat tells


def live_lease(uri: str, run_id: str) -> str | None:
    """``pid ... on host ...`` when the run's lease tag names a live job, else None (reads the
    tag only; `RunLease.acquire` is the atomic check)."""
    tags = MlflowClient(uri).get_run(run_id).data.tags
    holder = _read_holder(tags.get(LEASE_TAG))
    return _describe(holder) if holder is not None and _lease_alive(holder, False) else None


class _LockFile:
    """An exclusive OS lock (flock) on a file, dropped by the OS when the process dies; the
    file holds the holder's lease and is removed on release."""

    def __init__(self, path: Path) -> None:
        self.path, self._fd = path, -1

    def try_acquire(self) -> bool:
        """Take the lock without waiting; False if another process holds it."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                return False
            except BaseException:
                os.close(fd)
                raise
            try:  # a releasing holder may have removed the file between open and flock
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                self._fd = fd
                return True
            os.close(fd)

    def write(self, text: str) -> None:
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, text.encode(), 0)

    def holder(self) -> dict[str, Any] | None:
        """The lease written by the process holding the lock (it writes just after locking)."""
        for _ in range(20):
            try:
                found = _read_holder(self.path.read_text())
            except OSError:
                found = None
            if found is not None:
                return found
            time.sleep(0.05)
        return None

    def release(self) -> None:
        if self._fd < 0:
            return
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()  # while still locked: nobody can lock the old file after this
        os.close(self._fd)
        self._fd = -1


class RunLease:
    """A running job's hold on its run: an OS lock beside a sqlite store
    (``<db>.leases/<run_id>.lock``) and the tag `LEASE_TAG` (host, pid, time), refreshed every
    `LEASE_HEARTBEAT_S` by a daemon thread. A resume refuses a run whose lease is alive."""

    def __init__(self, uri: str, run_id: str, lock: _LockFile | None) -> None:
        self.uri, self.run_id, self._lock = uri, run_id, lock
        self.token = uuid.uuid4().hex
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def value(self) -> str:
        """The tag's value now."""
        return json.dumps(
            {
                "host": socket.gethostname(),
                "pid": os.getpid(),
                "time": round(time.time(), 1),
                "token": self.token,
            }
        )

    @classmethod
    def acquire(cls, uri: str, run_id: str, existing: bool = True) -> RunLease:
        """Hold ``run_id``; for an ``existing`` run raise `RunStillRunning` if its lease is
        alive. Atomic through the OS lock for a sqlite store; with a tracking server the last
        writer of the tag wins after `LEASE_SETTLE_S`."""
        lock = _lock_file(uri, run_id)
        if lock is not None and not lock.try_acquire():
            raise RunStillRunning(
                f"resume: run {run_id} is still running ({_describe(lock.holder())})"
            )
        lease = cls(uri, run_id, lock)
        try:
            if lock is not None:
                lock.write(lease.value())
            if existing:
                lease._check_tag(lock is not None)
        except BaseException:
            if lock is not None:
                lock.release()
            raise
        return lease

    def _check_tag(self, os_lock_is_ours: bool) -> None:
        client = MlflowClient(self.uri)
        holder = _read_holder(client.get_run(self.run_id).data.tags.get(LEASE_TAG))
        if holder is not None and _lease_alive(holder, os_lock_is_ours):
            raise RunStillRunning(
                f"resume: run {self.run_id} is still running ({_describe(holder)})"
            )
        if os_lock_is_ours:
            return
        client.set_tag(self.run_id, LEASE_TAG, self.value())  # no OS lock: claim, then check
        time.sleep(LEASE_SETTLE_S)
        holder = _read_holder(client.get_run(self.run_id).data.tags.get(LEASE_TAG))
        if holder is None or holder.get("token") != self.token:
            raise RunStillRunning(
                f"resume: run {self.run_id} is still running ({_describe(holder)})"
            )

    def start(self) -> None:
        """Set the tag and refresh it in a daemon thread until `release`."""
        client = MlflowClient(self.uri)
        client.set_tag(self.run_id, LEASE_TAG, self.value())

        def beat() -> None:
            while not self._stop.wait(LEASE_HEARTBEAT_S):
                try:
                    client.set_tag(self.run_id, LEASE_TAG, self.value())
                except Exception as err:  # a blip of the store: try again next time
                    _log.warning("lease heartbeat of run %s failed: %s", self.run_id, err)

        self._thread = threading.Thread(target=beat, name=f"lease-{self.run_id}", daemon=True)
        self._thread.start()

    def release(self) -> None:
        """Stop the heartbeat, remove the tag, drop the OS lock."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            try:
                MlflowClient(self.uri).delete_tag(self.run_id, LEASE_TAG)
            except Exception as err:  # a dead pid / stale heartbeat reads as released anyway
                _log.warning("could not remove the lease tag of run %s: %s", self.run_id, err)
        if self._lock is not None:
            self._lock.release()


def _lock_file(uri: str, run_id: str) -> _LockFile | None:
    db = _sqlite_path(uri)
    if fcntl is None or db is None or not db.parent.is_dir():
        return None
    return _LockFile(db.parent / f"{db.name}.leases" / f"{run_id}.lock")
