"""An Optuna study of N trials (default 20) interrupted with Ctrl-C (SIGINT) after K finished
trials and resumed by rerunning the same command; checks that the study ends with N finished
trials and that its best trial is the best child recorded in MLflow.

    python benchmarks/search_resume.py [--trials 20] [--interrupt-after 5] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import json
import signal
import sqlite3
import subprocess
import tempfile
import time
from pathlib import Path

import optuna
from mlflow.tracking import MlflowClient

JOB = ["experiment=tiny", "tracking.log_model=false"]


def _finished(db: Path) -> int:
    if not db.is_file():
        return 0
    try:
        with sqlite3.connect(db) as con:
            return con.execute(
                "SELECT COUNT(*) FROM trials WHERE state IN ('COMPLETE', 'PRUNED')"
            ).fetchone()[0]
    except sqlite3.OperationalError:  # tables not created yet
        return 0


def _ctrl_c_enabled() -> None:
    """Children of a background shell start with SIGINT ignored; give the search Ctrl-C back."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--interrupt-after", type=int, default=5)
    ap.add_argument("--search", default="deepdmd_small")
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    work = args.workdir or Path(tempfile.mkdtemp(prefix="ssprog-search-"))
    work.mkdir(parents=True, exist_ok=True)
    db, uri = work / "optuna.db", f"sqlite:///{work.resolve() / 'mlflow.db'}"
    cmd = [
        "ssprog-search",
        f"search={args.search}",
        f"search.n_trials={args.trials}",
        *JOB,
        f"tracking.tracking_uri={uri}",
    ]
    t0 = time.perf_counter()
    first = subprocess.Popen(
        cmd,
        cwd=work,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        preexec_fn=_ctrl_c_enabled,
    )
    while _finished(db) < args.interrupt_after and first.poll() is None:
        time.sleep(1)
    time.sleep(3)  # into the next trial
    first.send_signal(signal.SIGINT)
    first_code = first.wait(timeout=300)
    at_interrupt = _finished(db)
    second = subprocess.run(cmd, cwd=work, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    study = optuna.load_study(study_name=args.search, storage=f"sqlite:///{db}")
    client = MlflowClient(uri)
    parent = client.get_run(study.user_attrs["mlflow_parent_run_id"])
    kids = client.search_runs(
        [parent.info.experiment_id], f"tags.`mlflow.parentRunId` = '{parent.info.run_id}'"
    )
    best = study.best_trial
    result = {
        "trials": args.trials,
        "interrupted_after_finished": at_interrupt,
        "first_exit_code": first_code,
        "resume_exit_code": second.returncode,
        "states": {
            s.name: sum(t.state == s for t in study.trials) for s in optuna.trial.TrialState
        },
        "best_trial": best.number,
        "best_value": best.value,
        "best_run_id_study": best.user_attrs.get("mlflow_run_id"),
        "best_run_id_mlflow_report": parent.data.tags.get("best_run_id"),
        "parent_status": parent.info.status,
        "children": len(kids),
        "children_status": {
            s: sum(k.info.status == s for k in kids) for s in ("FINISHED", "KILLED", "FAILED")
        },
        "same_best": best.user_attrs.get("mlflow_run_id") == parent.data.tags.get("best_run_id"),
        "wall_s": round(wall, 1),
        "workdir": str(work),
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
