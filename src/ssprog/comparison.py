"""Side-by-side experiments, at the edge: compose jobs as the ``ssprog`` app would, run them as
nested MLflow children of one parent run, and program a finished job's model for other
targets on the true ODE (true optima computed once per process, `ssprog.optimum_cache`)."""

from __future__ import annotations

import contextlib
import dataclasses
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import mlflow
import numpy as np
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import DictConfig, OmegaConf

from ssprog.conf import CONF_DIR
from ssprog.config.validate import validate
from ssprog.models.koopman import KoopmanModel
from ssprog.models.serialize import load_model
from ssprog.optimum_cache import verify_job
from ssprog.pipeline import run_job
from ssprog.programming.objectives import Objective
from ssprog.programming.spec import ProgramSpec
from ssprog.stages.program import Programmed, ProgramSettings, program_model
from ssprog.stages.verify import Verified, VerifySettings
from ssprog.systems.base import System
from ssprog.tracking import ensure_experiment, resolve_tracking_uri

T = TypeVar("T")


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


def _read_artifact(uri: str, run_id: str, where: str, read: Callable[[str], T]) -> T:
    """``read`` applied to the artifact ``where`` of run ``run_id``, downloaded into a
    temporary folder that is gone afterwards."""
    with tempfile.TemporaryDirectory() as tmp:
        path = mlflow.artifacts.download_artifacts(
            run_id=run_id, artifact_path=where, tracking_uri=uri, dst_path=tmp
        )
        return read(path)


def job_model(uri: str, run_id: str, member: int = 0) -> KoopmanModel:
    """The `KoopmanModel` a finished job logged (``model/koopman.pt``; an ensemble's other
    members: ``member=k``, ``model/member<k>/koopman.pt``)."""
    where = "model/koopman.pt" if member == 0 else f"model/member{member}/koopman.pt"
    return _read_artifact(uri, run_id, where, load_model)


def job_config(uri: str, run_id: str) -> DictConfig:
    """The resolved config a finished job logged (``config.yaml``): the settings it ran with,
    whatever overrides composed them."""
    return _read_artifact(
        uri, run_id, "config.yaml", lambda path: OmegaConf.create(Path(path).read_text())
    )


def job_members(uri: str, run: mlflow.entities.Run) -> list[KoopmanModel]:
    """Every member of a finished ensemble job (one model for a single-model job)."""
    k = int(float(run.data.params.get("model.ensemble", "1")))
    return [job_model(uri, run.info.run_id, j) for j in range(k)]


def program_and_verify(
    cfg: DictConfig,
    system: System,
    objective: Objective,
    model: KoopmanModel,
    train_U: np.ndarray | None = None,
    n_random: int | None = None,
    spec: ProgramSpec | None = None,
) -> tuple[Programmed, Verified]:
    """The job's program and verification stages for ``model``, as the pipeline runs them (on
    the conservation class where there is one; the true optimum once per process; ``spec``:
    the program's constraints, input cost and fixed inputs). ``n_random`` overrides
    ``program.verify.n_random``."""
    settings_p = ProgramSettings.from_mapping(cfg.program, cfg.seed)
    programmed = program_model(model, system, objective, settings_p, train_U, spec=spec)
    settings = VerifySettings.from_mapping(cfg.program.verify)
    if n_random is not None:
        settings = dataclasses.replace(settings, n_random=n_random)
    verified = verify_job(cfg, system, objective, programmed, settings, spec)
    return programmed, verified


def program_target(cfg: DictConfig, model: KoopmanModel, target: str) -> dict[str, object]:
    """Program ``model`` for ``target`` as the job's program group says, verify u* on the true
    ODE and return u* and the regret (the true optimum computed once per process)."""
    cfg = cfg.copy()
    cfg.program.target = target
    v = validate(cfg)
    programmed, verified = program_and_verify(
        cfg, v.system, v.objective, model, n_random=0, spec=v.spec
    )
    return {
        "u_star": programmed.u_star.tolist(),
        "at_vertex": programmed.result.at_vertex,
        "regret": verified.regret,
    }
