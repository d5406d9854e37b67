"""Side-by-side experiments, at the edge: compose jobs as the ``ssprog`` app would, run them as
nested MLflow children of one parent run, and program a finished job's model for other
targets on the true ODE (true optima computed once per process, `ssprog.optimum_cache`)."""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import mlflow
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig

from ssprog.cli import CONF_DIR
from ssprog.config.validate import build_objective, validate
from ssprog.models.koopman import KoopmanModel
from ssprog.models.serialize import load_model
from ssprog.optimum_cache import shared_true_optimum
from ssprog.pipeline import run_job
from ssprog.programming.solve import solve_program
from ssprog.programming.steady_state import SteadyStateMap
from ssprog.tracking import ensure_experiment, resolve_tracking_uri
from ssprog.verification import steady_state_or_raise


def compose_job(overrides: Sequence[str]) -> DictConfig:
    """``conf/config.yaml`` composed with ``overrides``."""
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


@dataclass
class Parent:
    """An MLflow parent run created inactive, so that every job can start its own run."""

    uri: str
    experiment: str
    experiment_id: str
    run_id: str
    client: mlflow.MlflowClient = field(repr=False)

    def job_overrides(self, run_name: str) -> list[str]:
        """Overrides that log a job into this store, nested under this run."""
        return [
            f"tracking.tracking_uri={self.uri}",
            f"tracking.experiment_name={self.experiment}",
            f"tracking.parent_run_id={self.run_id}",
            f"tracking.run_name={run_name}",
        ]

    def run_job(self, overrides: Sequence[str], run_name: str) -> tuple[str, mlflow.entities.Run]:
        """Run one job as a child; returns its status text ("ok" or the error) and its run."""
        try:
            run_job(compose_job([*overrides, *self.job_overrides(run_name)]))
            status = "ok"
        except Exception as err:  # the child is FAILED with the error tagged; go on
            status = f"FAILED: {type(err).__name__}: {str(err).splitlines()[0][:160]}"
        (child,) = self.client.search_runs(
            [self.experiment_id],
            f"tags.mlflow.parentRunId = '{self.run_id}' and tags.mlflow.runName = '{run_name}'",
        )
        return status, child


@contextlib.contextmanager
def parent_run(
    tracking_uri: str | None, experiment: str, run_name: str, params: Mapping[str, object] = ()
) -> Iterator[Parent]:
    """A parent run that ends FINISHED, or FAILED / KILLED with the error as a tag."""
    uri = resolve_tracking_uri(tracking_uri)
    exp_id = ensure_experiment(uri, experiment)
    mlflow.set_tracking_uri(uri)
    client = mlflow.MlflowClient(uri)
    pid = client.create_run(exp_id, run_name=run_name).info.run_id
    for key, val in dict(params).items():
        client.log_param(pid, key, str(val)[:6000])
    try:
        yield Parent(uri, experiment, exp_id, pid, client)
    except BaseException as err:
        client.set_tag(pid, "error", f"{type(err).__name__}: {err}"[:5000])
        client.set_terminated(pid, "KILLED" if isinstance(err, KeyboardInterrupt) else "FAILED")
        raise
    client.set_terminated(pid, "FINISHED")


def job_model(uri: str, run_id: str) -> KoopmanModel:
    """The `KoopmanModel` a finished job logged (``model/koopman.pt``)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = mlflow.artifacts.download_artifacts(
            run_id=run_id, artifact_path="model/koopman.pt", tracking_uri=uri, dst_path=tmp
        )
        return load_model(path)


def program_target(cfg: DictConfig, model: KoopmanModel, target: str) -> dict[str, object]:
    """Program ``model`` for ``target`` as the job's program group says, verify u* on the true
    ODE and return u* and the regret (the true optimum computed once per process)."""
    cfg = cfg.copy()
    cfg.program.target = target
    v = validate(cfg)
    p, vc, system = cfg.program, cfg.program.verify, v.system
    obj = build_objective(p, system)
    ss = SteadyStateMap(model, newton_tol=p.newton_tol, newton_maxiter=p.newton_maxiter)
    prog = solve_program(
        ss,
        obj,
        system.input_bounds,
        constraints=ss.constraints(p.stability_margin),
        n_grid=p.n_grid,
        n_best=p.n_best,
    )
    x = steady_state_or_raise(system, prog.u_star, system.x0, tol=vc.tol, max_time=vc.max_time)
    opt, _ = shared_true_optimum(cfg, system, obj)
    return {
        "u_star": prog.u_star.tolist(),
        "at_vertex": prog.at_vertex,
        "regret": obj.regret(opt.value, float(obj.value(x))),
    }
