"""Tracking against a real ``mlflow server`` on 127.0.0.1 with served artifacts, and the UI check:
headless Chromium renders the run pages with their figures, files and the sweep table."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import matplotlib.image as mpimg
import mlflow
import pytest
from sweep_helpers import FAST, run_ssprog, runs_by_kind

pytestmark = pytest.mark.slow  # an MLflow server and whole jobs

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """A real MLflow tracking server serving artifacts from its own folder."""
    root = tmp_path_factory.mktemp("server")
    port = _free_port()
    env = {**os.environ, "MLFLOW_SERVER_ENABLE_JOB_EXECUTION": "false"}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mlflow",
            "server",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--backend-store-uri",
            f"sqlite:///{root / 'server.db'}",
            "--serve-artifacts",
            "--artifacts-destination",
            str(root / "artifacts"),
            "--workers",
            "1",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
        start_new_session=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 240
        while True:
            try:
                with urllib.request.urlopen(f"{url}/health", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                pass
            assert proc.poll() is None, "mlflow server exited"
            assert time.monotonic() < deadline, "mlflow server did not start"
            time.sleep(1)
        yield url, root / "artifacts"
    finally:
        os.killpg(proc.pid, signal.SIGTERM)  # the server and the workers it started
        proc.wait(timeout=30)


@pytest.fixture(scope="module")
def remote_sweep(server, tmp_path_factory, request):
    """A one-job sweep tracked by the server: (url, artifacts dir, parent, child)."""
    url, artifacts = server
    mp = pytest.MonkeyPatch()
    request.addfinalizer(mp.undo)
    sweep_dir = tmp_path_factory.mktemp("sweep")
    mp.chdir(sweep_dir)
    assert (
        run_ssprog(
            [
                "-m",
                *FAST,
                "tracking.figures=true",  # the UI shows them
                f"tracking.tracking_uri={url}",
                "seed=0",
                f"hydra.sweep.dir={sweep_dir / 'multirun'}",
            ],
            mp,
        )
        == 0
    )
    (parent,), (child,) = runs_by_kind(url)
    return url, artifacts, parent, child


def test_runs_and_artifacts_go_to_the_remote_server(remote_sweep, tmp_path):
    url, artifacts, parent, child = remote_sweep
    assert parent.info.status == child.info.status == "FINISHED"
    assert child.data.tags["mlflow.parentRunId"] == parent.info.run_id
    assert child.info.artifact_uri.startswith("mlflow-artifacts:")  # served, not a local path
    stored = {
        p.relative_to(artifacts).as_posix().split("/artifacts/", 1)[1]
        for p in artifacts.rglob("*")
        if p.is_file()
    }
    assert {
        "figures/prediction_vs_truth.png",
        "model/koopman.pt",
        "programming.json",
        "report/children.csv",
        "report/children.md",
    } <= stored
    local = mlflow.artifacts.download_artifacts(
        run_id=child.info.run_id,
        artifact_path="programming.json",
        tracking_uri=url,
        dst_path=str(tmp_path),
    )
    assert os.path.getsize(local) > 0


def _chromium(*args: str) -> str:
    out = subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--virtual-time-budget=20000",
            "--window-size=1400,1000",
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    return out.stdout


def _rendered(url: str, *needles: str, tries: int = 3) -> str:
    """The page's DOM once it shows every needle (a loaded machine can end Chromium's virtual
    time before the UI has fetched an artifact: the page is loaded again, up to ``tries``)."""
    for _ in range(tries):
        dom = _chromium("--dump-dom", url)
        if all(n in dom for n in needles):
            break
    return dom


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install chromium)")
def test_mlflow_ui_shows_figures_files_and_the_sweep_table(remote_sweep, tmp_path):
    url, _, parent, child = remote_sweep
    page = f"{url}/#/experiments/{child.info.experiment_id}/runs"
    figure = f"{page}/{child.info.run_id}/artifacts/figures/prediction_vs_truth.png"
    names = ("figures", "model", "checkpoints", "programming.json", "config.yaml")
    dom = _rendered(figure, *names, "prediction_vs_truth.png")
    for name in (*names, "prediction_vs_truth.png"):
        assert name in dom, name
    needles = (child.info.run_id, "test_multistep_rel_err")
    table = _rendered(f"{page}/{parent.info.run_id}/artifacts/report/children.md", *needles)
    assert all(n in table for n in needles)
    shot = tmp_path / "run_page.png"
    _chromium(f"--screenshot={shot}", figure)
    pixels = mpimg.imread(shot)
    assert pixels.shape[:2] == (1000, 1400) and pixels[..., :3].std() > 0.05  # not blank
