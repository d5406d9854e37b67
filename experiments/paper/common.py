"""Shared pieces of the paper-figure scripts: train through the normal pipeline (or reuse the
latest finished run of the same name), program a logged model for another target, draw the
target-over-time panels, save the PNG under experiments/paper/figures/ and log it to MLflow."""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mlflow  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from hydra.core.global_hydra import GlobalHydra  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from ssprog.comparison import program_and_verify  # noqa: E402
from ssprog.conf import CONF_DIR  # noqa: E402
from ssprog.config.validate import validate  # noqa: E402
from ssprog.models.koopman import KoopmanModel  # noqa: E402
from ssprog.models.serialize import load_model  # noqa: E402
from ssprog.pipeline import run_job  # noqa: E402
from ssprog.recorder import programming_report  # noqa: E402
from ssprog.simulate import simulate  # noqa: E402
from ssprog.systems.base import System  # noqa: E402
from ssprog.tracking import (  # noqa: E402
    ensure_experiment,
    job_params,
    resolve_tracking_uri,
    tracked_run,
)

HERE = Path(__file__).resolve().parent
FIG_DIR = HERE / "figures"
EXPERIMENT = "paper"


def parse_args(description: str) -> argparse.Namespace:
    """--tracking-uri (default: $MLFLOW_TRACKING_URI, else sqlite:///<repo>/mlflow.db),
    --retrain, and extra Hydra overrides for the training job."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument(
        "--tracking-uri",
        default=None,
        help="MLflow store (default $MLFLOW_TRACKING_URI or <repo>/mlflow.db)",
    )
    parser.add_argument(
        "--retrain",
        action="store_true",
        help="train even if a finished run of the same name exists",
    )
    parser.add_argument(
        "--reuse-run",
        default=None,
        metavar="RUN_ID",
        help="reuse this finished run's model (any experiment) instead",
    )
    parser.add_argument("overrides", nargs="*", help="extra Hydra overrides for the job")
    args = parser.parse_args()
    default = os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{HERE.parents[1] / 'mlflow.db'}"
    args.tracking_uri = resolve_tracking_uri(args.tracking_uri or default)
    torch.set_num_threads(1)
    return args


def compose_job(overrides: list[str]) -> DictConfig:
    """The pipeline's config tree composed with ``overrides``."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


FREE_KEYS = ("tracking.", "torch_threads", "trainer.enable_progress_bar")  # may differ on reuse


def latest_run(
    uri: str, run_name: str, params: dict[str, str] | None = None
) -> mlflow.entities.Run | None:
    """The newest FINISHED run called ``run_name`` in the paper experiment, if any; with
    ``params`` (`ssprog.tracking.job_params`), the newest whose params all match, apart from
    `FREE_KEYS` (a run trained with other settings is named and skipped)."""
    client = mlflow.MlflowClient(uri)
    exp = client.get_experiment_by_name(EXPERIMENT)
    if exp is None:
        return None
    runs = client.search_runs(
        [exp.experiment_id],
        f"attributes.run_name = '{run_name}' and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time DESC"],
        max_results=50,
    )
    for run in runs:
        diff = sorted(
            k
            for k, v in (params or {}).items()
            if not k.startswith(FREE_KEYS) and run.data.params.get(k) != v
        )
        if not diff:
            return run
        k = diff[0]
        print(
            f"not reusing run {run.info.run_id} ({run_name}): {k} was "
            f"{run.data.params.get(k)}, now {params[k]} ({len(diff)} settings differ)"
        )
    return None


def get_or_train(
    uri: str,
    run_name: str,
    overrides: list[str],
    retrain: bool = False,
    reuse_run: str | None = None,
) -> tuple[mlflow.entities.Run, list[str]]:
    """Reuse run ``reuse_run`` or the newest finished run ``run_name``, or run the pipeline
    job to make it. Returns the run and the full overrides of its job."""
    full = [
        *overrides,
        f"tracking.tracking_uri={uri}",
        f"tracking.experiment_name={EXPERIMENT}",
        f"tracking.run_name={run_name}",
        "torch_threads=1",
        "trainer.enable_progress_bar=false",
    ]
    cfg = compose_job(full)
    if reuse_run:
        run = mlflow.MlflowClient(uri).get_run(reuse_run)
        if run.info.status != "FINISHED":
            raise SystemExit(f"--reuse-run {reuse_run}: run is {run.info.status}, not FINISHED")
    elif retrain:
        run = None
    else:  # validate fills the sizes left as ??? so that the params compare as logged
        validate(cfg)
        run = latest_run(uri, run_name, job_params(cfg))
    if run is None:
        run_job(cfg)
        run = latest_run(uri, run_name)
    else:
        print(f"reusing run {run.info.run_id} ({run_name})")
    return run, full


def run_artifact(uri: str, run_id: str, path: str, dst: str) -> Path:
    """Download one artifact of a run."""
    return Path(
        mlflow.artifacts.download_artifacts(
            run_id=run_id, artifact_path=path, tracking_uri=uri, dst_path=dst
        )
    )


def run_model(uri: str, run_id: str) -> KoopmanModel:
    """The Koopman model a run logged (model/koopman.pt)."""
    with tempfile.TemporaryDirectory() as tmp:
        return load_model(run_artifact(uri, run_id, "model/koopman.pt", tmp))


def run_programming(uri: str, run_id: str) -> dict:
    """A run's programming.json."""
    with tempfile.TemporaryDirectory() as tmp:
        return json.loads(run_artifact(uri, run_id, "programming.json", tmp).read_text())


def program_logged_model(
    uri: str, source: mlflow.entities.Run, overrides: list[str], target: str
) -> dict:
    """Program the model of run ``source`` for another ``target`` and verify u* on the true
    ODE with the pipeline's own stages (`ssprog.comparison.program_and_verify`), logged as a
    new run tagged with the source run."""
    cfg = compose_job([*overrides, f"program.target={target}"])
    v = validate(cfg)
    model = run_model(uri, source.info.run_id)
    exp_id = ensure_experiment(uri, EXPERIMENT)
    mlflow.set_tracking_uri(uri)
    name = f"{source.info.run_name}-{target}"
    with tracked_run(exp_id, run_name=name, tags={"model_from_run": source.info.run_id}):
        programmed, verified = program_and_verify(cfg, v.system, v.objective, model, n_random=0)
        result = programming_report(v.objective, v.system.x0, programmed, verified)
        mlflow.log_dict(result, "programming.json")
        keys = ("regret", "predicted_objective", "true_objective_at_u_star", "true_optimum_value")
        mlflow.log_metrics(
            {**{f"Kx_{k}": x for k, x in programmed.facts.items()}, **{k: result[k] for k in keys}}
        )
        result["run_id"] = mlflow.active_run().info.run_id
    return result


def target_panels(
    system: System, cases: list[tuple[str, int, np.ndarray]], u_random: np.ndarray, n_steps: int
) -> tuple[Figure, dict]:
    """Paper Figs. 2 / 3: for each (name, state index, u*) the true target over time from
    system.x0 under u* (black dashed) and under the random inputs (grey). Returns the figure
    and, per target, the final values under u* and the best random input."""
    fig, axes = plt.subplots(
        1, len(cases), figsize=(5.2 * len(cases), 3.8), constrained_layout=True
    )
    t = np.arange(n_steps + 1) * system.dt
    x0 = np.broadcast_to(system.x0, (len(u_random) + 1, system.n_states))
    facts = {}
    for ax, (name, idx, u_star) in zip(np.atleast_1d(axes), cases, strict=True):
        traj = simulate(system, x0, np.vstack([u_star, u_random]), n_steps)[..., idx]
        for k, y in enumerate(traj[1:]):
            ax.plot(t, y, color="0.65", lw=1, label="random inputs" if k == 0 else None)
        ax.plot(t, traj[0], "k--", lw=2.2, label=f"u* = {np.round(u_star, 3).tolist()}")
        ax.set(xlabel="time", ylabel=name, title=f"{name} under u* and random u")
        ax.legend(frameon=False, fontsize=8)
        facts[name] = {
            "final_under_u_star": float(traj[0, -1]),
            "best_final_under_random": float(traj[1:, -1].max()),
        }
    return fig, facts


def save_and_log(fig: Figure, name: str, uri: str, run_ids: list[str]) -> Path:
    """Write figures/<name> and log it under figures/ of each run."""
    FIG_DIR.mkdir(parents=True, exist_ok=True)
    path = FIG_DIR / name
    fig.savefig(path, dpi=130)
    plt.close(fig)
    client = mlflow.MlflowClient(uri)
    for run_id in run_ids:
        client.log_artifact(run_id, str(path), artifact_path="figures")
    print(f"wrote {path}")
    return path
