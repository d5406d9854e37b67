"""``run_loop``: the rounds of one design-test-learn loop, each an ordinary ensemble job (its
data prepared here, `ssprog.pipeline.run_job(prepared=...)`) nested under one parent run."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from mlflow.entities import Run
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig

from ssprog.config.validate import Validated, validate
from ssprog.data.trajectories import TrajectoryData
from ssprog.loop import runs
from ssprog.loop.report import Row, finish, row_of
from ssprog.loop.settings import LoopSettings, loop_key, loop_settings
from ssprog.pipeline import run_job
from ssprog.stages import design
from ssprog.stages.program import ProgramSettings
from ssprog.tracking import ensure_experiment, flatten, resolve_tracking_uri

log = logging.getLogger("ssprog.loop")
AWAITING = "awaiting measurements"


@dataclass
class Loop:
    """One loop's settings, validated job, store, parent run and base data."""

    s: LoopSettings
    job: DictConfig
    v: Validated
    client: MlflowClient
    uri: str
    exp_id: str
    parent: str
    base: TrajectoryData
    n_base: int
    rows: list[Row] = field(default_factory=list)

    @property
    def seed(self) -> int:
        return int(self.job.seed)

    def candidates(self, u_star: np.ndarray) -> np.ndarray:
        """The scrambled-Sobol candidate inputs scored by the members' spread, in the part of
        the box within ``loop.explore_radius`` of ``u_star`` (the same points every round
        where the radius covers the whole box)."""
        box = design.local_box(self.v.system, u_star, self.s.explore_radius)
        return design.sobol_inputs(self.v.system, self.s.n_candidates, self.seed, box=box)


@dataclass
class LoopResult:
    """What a loop call did: its parent run, the rows of every round so far, the stop reason."""

    parent: str
    rows: list[Row]
    stop: str


def job_config(cfg: DictConfig, s: LoopSettings) -> DictConfig:
    """The rounds' job config: the loop's held-out sizes; a generator draws round 0's
    ``initial_trajectories`` plus the held-out trajectories."""
    job = cfg.copy()
    job.dataset.n_val, job.dataset.n_test = s.n_val, s.n_test
    if "n_trajectories" in job.dataset.generator:
        job.dataset.generator.n_trajectories = s.initial_trajectories + s.n_val + s.n_test
    return job


def run_loop(cfg: DictConfig) -> LoopResult:
    """Run (or resume) the loop of ``cfg`` (a config composed with ``loop=default``)."""
    s = loop_settings(cfg)
    key = loop_key(cfg)
    job = job_config(cfg, s)
    v = validate(job.copy())  # the system, the objective and the data source (a CSV read)
    uri = resolve_tracking_uri(job.tracking.tracking_uri)
    exp_id = ensure_experiment(uri, job.tracking.experiment_name, job.tracking.artifact_location)
    client = MlflowClient(uri)
    params = {f"loop.{k}": str(x) for k, x in flatten(dict(cfg.loop)).items()}
    parent = runs.open_parent(client, exp_id, key, s.resume, params)
    log.info("loop %s: parent run %s in %s", key, parent, uri)
    base = v.data_source(system=v.system, seed=job.seed)
    tags = client.get_run(parent).data.tags
    n_base = int(tags.get("loop_n_base", base.n_trajectories))
    client.set_tag(parent, "loop_n_base", str(n_base))
    lp = Loop(s, job, v, client, uri, exp_id, parent, base, n_base)
    try:
        stop = _measured(lp) if s.measured else _rounds(lp)
    except BaseException as err:
        client.set_tag(parent, "error", f"{type(err).__name__}: {err}"[:5000])
        client.set_terminated(parent, "KILLED" if isinstance(err, KeyboardInterrupt) else "FAILED")
        raise
    finish(client, parent, lp.rows, stop)
    return LoopResult(parent, lp.rows, stop)


def _rounds(lp: Loop) -> str:
    """Simulated experiments: rounds until the interval is narrow enough or max_rounds ran;
    FINISHED rounds are read back, not rerun."""
    s, system = lp.s, lp.v.system
    gen = lp.job.dataset.generator
    done = runs.finished_rounds(lp.client, lp.exp_id, lp.parent)
    tried = np.empty((0, system.n_inputs))
    for r in range(s.max_rounds):
        data = lp.base
        if len(tried):
            new = design.experiments(
                system, tried, gen.n_steps, gen.get("substeps", 1), s.experiment_segments
            )
            data = design.concat(lp.base, new)
        run = done.get(r) or _run_round(lp, r, data, len(tried))
        lp.rows.append(row_of(run, r))
        if lp.rows[-1].width < s.tol:
            return "tol"
        if r == s.max_rounds - 1:
            return "max_rounds"
        tried = np.vstack([tried, _next_inputs(lp, run, r, tried)])
    raise AssertionError("unreachable")


def _run_round(lp: Loop, r: int, data: TrajectoryData, n_experiments: int) -> Run:
    """Round ``r``'s job on ``data`` as a child of the parent (tag ``loop_round``)."""
    prepared = design.round_data(data, lp.n_base, lp.s.n_val, lp.s.n_test, lp.seed)
    child = lp.job.copy()
    child.tracking.parent_run_id = lp.parent
    child.tracking.run_name = f"round-{r}"
    tags = {runs.ROUND_TAG: str(r), "loop_strategy": lp.s.strategy}
    log.info("loop round %d: %d training trajectories", r, prepared.train.n_trajectories)
    run_job(child, tags=tags, prepared=prepared)
    run = runs.child_of_round(lp.client, lp.exp_id, lp.parent, r)
    rid = run.info.run_id
    lp.client.log_metric(rid, "loop_n_experiments", n_experiments)
    lp.client.log_metric(rid, "loop_n_train", prepared.train.n_trajectories)
    lp.client.set_tag(rid, "loop_n_trajectories", str(data.n_trajectories))
    return lp.client.get_run(rid)


def _next_inputs(lp: Loop, run: Run, r: int, tried: np.ndarray) -> np.ndarray:
    """The inputs of the experiments after round ``r`` (1 + explore of them), also saved on
    the round's run (``loop/next.json``) and read back from there on a resume."""
    saved = runs.load_json(lp.client, run.info.run_id, runs.NEXT)
    if saved is not None:
        return np.asarray(saved["inputs"], float).reshape(-1, lp.v.system.n_inputs)
    s, system = lp.s, lp.v.system
    if s.strategy == "program":
        prog = runs.load_json(lp.client, run.info.run_id, "programming.json") or {}
        if prog.get("u_star") is None:
            raise RuntimeError(f"loop round {r}: the job found no u* ({prog.get('status')})")
        u = np.asarray(prog["u_star"], float)[None]
        nxt = np.vstack([u, _disputed(lp, run, u[0], np.vstack([tried, u]))]) if s.explore else u
    else:
        nxt = design.baseline_inputs(system, s.strategy, design.n_new(s.explore), lp.seed, r)
    lp.client.log_dict(run.info.run_id, {"strategy": s.strategy, "inputs": nxt.tolist()}, runs.NEXT)
    return nxt


def _disputed(lp: Loop, run: Run, u_star: np.ndarray, tried: np.ndarray) -> np.ndarray:
    """The ``explore`` candidates near ``u_star`` where the round's members disagree most on
    the objective."""
    k = int(lp.job.model.ensemble)
    models = runs.members(lp.uri, run.info.run_id, k)
    cand = lp.candidates(u_star)
    settings = ProgramSettings.from_mapping(lp.job.program)
    spread = design.objective_spread(models, lp.v.system, lp.v.objective, settings, cand)
    return design.most_disputed(cand, spread, lp.s.explore, tried, lp.v.system)


def _measured(lp: Loop) -> str:
    """Measured data: one round on the file's trajectories (none if the last FINISHED round
    already saw them all), then the next design written to ``loop.next``."""
    done = runs.finished_rounds(lp.client, lp.exp_id, lp.parent)
    N = lp.base.n_trajectories
    last = max(done) if done else None
    for r in sorted(done):
        lp.rows.append(row_of(done[r], r))
    if last is not None and done[last].data.tags.get("loop_n_trajectories") == str(N):
        r, run = last, done[last]
    else:
        r = 0 if last is None else last + 1
        run = _run_round(lp, r, lp.base, N - lp.n_base)
        lp.rows.append(row_of(run, r))
    tried = lp.base.U[lp.n_base :, 0]
    nxt = _next_inputs(lp, run, r, tried)
    _write_design(lp, nxt, N - lp.n_base)
    return AWAITING


def _write_design(lp: Loop, inputs: np.ndarray, first: int) -> None:
    """``loop.next``: one row per experiment to run next (``experiment, u0, u1, ...``)."""
    import pandas as pd

    names = list(lp.v.system.input_names)
    df = pd.DataFrame(inputs, columns=names)
    df.insert(0, "experiment", np.arange(first, first + len(inputs)))
    df.to_csv(lp.s.next, index=False)
    lp.client.log_text(lp.parent, df.to_csv(index=False), "loop/next_design.csv")
    log.info("loop: next design (%d experiments) written to %s", len(df), lp.s.next)
