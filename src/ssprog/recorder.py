"""One place that turns stage results into an MLflow run: params, metrics, tags, figures,
checkpoints, the model and ``programming.json`` (the logged layout is defined here)."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import mlflow
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from omegaconf import DictConfig, OmegaConf

from ssprog import plotting
from ssprog.models.serialize import save_model
from ssprog.programming.objectives import Objective
from ssprog.stages.data import PreparedData
from ssprog.stages.ensemble import Trust
from ssprog.stages.fit import Fitted
from ssprog.stages.program import Programmed
from ssprog.stages.verify import Verified
from ssprog.systems.base import System
from ssprog.tracking import redact_credentials, tracked_run

CURVES = ("train_loss", "val_multistep_rel_err")
log = logging.getLogger("ssprog")


def programming_report(
    objective: Objective,
    x0: np.ndarray,
    programmed: Programmed | None = None,
    verified: Verified | None = None,
    status: str | None = None,
    reason: str | None = None,
    premise: bool = False,
    outputs: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """``programming.json``: the target, the status and what the program and the verification
    found (``premise``: the true system did not settle before any training; ``outputs``: the
    system's reported outputs at u*, `output_report`)."""
    if premise:
        return {"target": objective.describe(), "status": status, "reason": reason}
    out: dict[str, Any] = {
        "target": objective.describe(),
        "sense": objective.sense,
        "status": status or (verified.status if verified is not None else "started"),
    }
    if programmed is not None:
        p = programmed.result
        out.update(
            u_star=p.u_star.tolist(),
            predicted_steady_state=p.x_pred.tolist(),
            predicted_objective=p.j_pred,
            active_bounds=p.active_bounds,
            at_vertex=p.at_vertex,
            **programmed.solution,
            starts=p.starts,
        )
        if programmed.note:
            out["model_note"] = programmed.note
        if programmed.plausibility is not None:  # negative / out-of-bounds predicted states
            out["plausibility"] = programmed.plausibility
        if programmed.robust is not None:  # every member's u* and the interval at u*
            out["ensemble"] = programmed.robust.to_dict()
    if verified is not None:
        v = verified
        out.update(
            true_steady_state_at_u_star=v.x_true.tolist(),
            true_objective_at_u_star=v.j_star,
            true_optimum_u=v.optimum.u.tolist(),
            true_optimum_steady_state=v.optimum.x.tolist(),
            true_optimum_value=v.optimum.value,
            regret=v.regret,
            steady_state_rel_err_at_u_star=v.ss_rel_err,
            random_inputs=v.random_inputs(),
            x0=np.asarray(x0).tolist(),
            **v.stability_report(),
        )
        if v.spec is not None:  # constraints / input cost on the true system at u*
            out["spec"] = v.spec
    if outputs:
        out["outputs"] = dict(outputs)
    if reason is not None:
        out["reason"] = reason
    return out


class RunRecorder:
    """Records one job into the active MLflow run; ``out`` is a scratch folder for files."""

    def __init__(self, uri: str, run_id: str, out: Path, draw: bool = True) -> None:
        self.uri, self.run_id, self.out = uri, run_id, out
        self.draw = draw  # False (``tracking.figures=false``): no figures are drawn or logged
        self._report: dict[str, Any] | None = None  # programming_report's arguments
        self._noise: str | None = None  # the training data's measurement noise (summary)

    @classmethod
    @contextlib.contextmanager
    def open(
        cls,
        uri: str,
        experiment_id: str,
        cfg: DictConfig,
        params: Mapping[str, str],
        out: Path,
        resumed: Any = None,
        tags: Mapping[str, str] | None = None,
        run_name: str | None = None,
    ) -> Iterator[RunRecorder]:
        """A new run (params, ``config.yaml``) or the continued run of ``resumed`` (a
        `ssprog.resume.ResumePoint`); ``programming.json`` is written once when it ends."""
        mlflow.set_tracking_uri(uri)
        with tracked_run(
            experiment_id,
            run_name=run_name or cfg.tracking.run_name,
            run_id=resumed.run_id if resumed else None,
            parent_run_id=cfg.tracking.get("parent_run_id"),
            tags=tags,
        ) as run:
            rec = cls(uri, run.info.run_id, out, draw=bool(cfg.tracking.get("figures", True)))
            if resumed is None:
                mlflow.log_params(params)
                mlflow.log_text(
                    redact_credentials(OmegaConf.to_yaml(cfg, resolve=True)), "config.yaml"
                )
            else:  # same run: params stay, allowed changes are named in the tag
                mlflow.set_tag("resumed_from", resumed.describe())
                mlflow.log_text(
                    redact_credentials(OmegaConf.to_yaml(cfg, resolve=True)), "config_resume.yaml"
                )
            try:
                yield rec
            except BaseException as err:  # what ran is kept, with why it stopped
                rec._stopped(err)
                raise
            finally:
                rec._write_programming()

    def metrics(self, values: Mapping[str, float]) -> None:
        """Log metrics (numbers only)."""
        mlflow.log_metrics(dict(values))

    def epoch_metrics(self, values: Mapping[str, float], step: int) -> None:
        """One epoch's training curves at optimiser ``step``, in one batch (as Lightning's
        MLflow logger writes them for a Lightning fit)."""
        mlflow.log_metrics({k: float(v) for k, v in values.items()}, step=step)

    def tags(self, values: Mapping[str, str]) -> None:
        """Set tags on the run."""
        mlflow.set_tags(dict(values))

    def figures(self, figs: Mapping[str, Figure]) -> None:
        """Save each figure as ``figures/<name>`` (PNG) and log it."""
        for name, fig in figs.items():
            path = self.out / "figures" / name
            path.parent.mkdir(parents=True, exist_ok=True)
            fig.savefig(path, dpi=130)
            plt.close(fig)
            mlflow.log_artifact(str(path), artifact_path="figures")

    def split(self, data: PreparedData) -> None:
        """The trajectory indices of train / val / test (``split.json``); with measurement
        noise, its standard deviation per state (``dataset_noise_std_<state>``)."""
        mlflow.log_dict(data.split_lists(), "split.json")
        self._noise = data.noise_note()
        if data.noise_std is not None:
            stds = zip(data.train.state_names, data.noise_std, strict=True)
            mlflow.log_metrics({f"dataset_noise_std_{n}": float(s) for n, s in stds})
            log.info(
                "measurement noise on the training / validation states (std per state %s); "
                "the test trajectories are noise-free",
                np.round(data.noise_std, 4).tolist(),
            )

    @property
    def checkpoint_dir(self) -> Path:
        """Where Lightning writes this job's checkpoints."""
        return self.out / "checkpoints"

    def upload_checkpoint(self, path: Path) -> None:
        """Copy one checkpoint file into the run now (survives a SIGKILL later)."""
        mlflow.log_artifact(str(path), "checkpoints")

    def checkpoints(self, member: int = 0) -> None:
        """Log the checkpoints of one fit (also after a failed or interrupted fit): the job's
        own model in ``checkpoints/``, an ensemble's member k in ``checkpoints/member<k>/``."""
        where = "checkpoints" if member == 0 else f"checkpoints/member{member}"
        folder = self.out / where
        if folder.is_dir():
            files = [p for p in folder.iterdir() if p.is_file()]
            for path in files:
                mlflow.log_artifact(str(path), artifact_path=where)

    def training_curves(self) -> None:
        """``figures/training_curves.png`` from the metric history logged during training."""
        if not self.draw:
            return
        client = mlflow.MlflowClient(self.uri)
        hist = {
            n: [(m.step, m.value) for m in client.get_metric_history(self.run_id, n)]
            for n in CURVES
        }
        self.figures({"training_curves.png": plotting.training_curves_figure(hist)})

    def member_metrics(self, member: int) -> Callable[[Mapping[str, float]], None]:
        """A metrics hook that names every metric ``member<k>_<name>``."""
        return lambda values: self.metrics({f"member{member}_{k}": v for k, v in values.items()})

    def model(
        self,
        fitted: Fitted,
        data: PreparedData,
        kwargs: Mapping[str, Any],
        system: System,
        pyfunc: bool,
        member: int = 0,
    ) -> None:
        """The fit's metrics, ``model/koopman.pt`` (an ensemble's other members:
        ``model/member<k>/koopman.pt``, metrics ``member<k>_*``) and (``pyfunc``) the MLflow
        pyfunc model."""
        (self.metrics if member == 0 else self.member_metrics(member))(fitted.metrics())
        folder = "model" if member == 0 else f"model/member{member}"
        path = self.out / folder / "koopman.pt"
        path.parent.mkdir(parents=True, exist_ok=True)
        save_model(
            fitted.estimator,
            data.x_scaler,
            data.u_scaler,
            path,
            dict(kwargs),
            system.state_names,
            system.input_names,
        )
        mlflow.log_artifact(str(path), artifact_path=folder)
        if pyfunc:
            _log_pyfunc(path, fitted, system)

    def programming(
        self,
        objective: Objective,
        x0: np.ndarray,
        programmed: Programmed | None = None,
        verified: Verified | None = None,
        *,
        status_tag: str | None = None,
        **kwargs: Any,
    ) -> None:
        """Keep what `programming_report` needs for ``programming.json``, written when the run
        ends (also when it fails); tag ``program_status``."""
        self._report = dict(
            objective=objective, x0=x0, programmed=programmed, verified=verified, **kwargs
        )
        if status_tag is not None:
            mlflow.set_tag("program_status", status_tag)

    def programmed(self, programmed: Programmed) -> None:
        """The solution's facts as metrics, the model's note as a tag."""
        self.metrics(programmed.solution)
        if programmed.note:
            mlflow.set_tag("model_note", programmed.note)

    def verified(
        self,
        verified: Verified,
        programmed: Programmed,
        times: Mapping[str, float],
    ) -> None:
        """The regret and what goes with it, as metrics and tags."""
        v, p = verified, programmed.result
        self.metrics(
            {
                "regret": v.regret,
                "true_objective_at_u_star": v.j_star,
                "true_optimum_value": v.optimum.value,
                "predicted_objective": p.j_pred,
                "steady_state_rel_err_at_u_star": v.ss_rel_err,
                "random_inputs_ss_rel_err": v.random_mean_error(),
                **{f"u_star_{j}": float(u) for j, u in enumerate(p.u_star)},
                **times,
                **spec_metrics(v),
            }
        )
        self.tags(
            {
                "program_status": v.status,
                "u_star_at_vertex": str(p.at_vertex),
                "true_optimum": "from this process's cache" if v.optimum_cached else "computed",
            }
        )

    def trust(self, trust: Trust, extra: Mapping[str, float]) -> None:
        """The ``u_star_trust`` tag (verdict and reasons) and the numbers behind it."""
        self.tags({"u_star_trust": trust.tag()[:5000]})
        self.metrics({**trust.metrics, **extra})

    def sweep_input(self, table: pd.DataFrame, figs: Mapping[str, Figure], seconds: float) -> None:
        """``sweep_input.csv`` (`ssprog.stages.sweep_input`), its figure, and its largest and
        mean regret and time as metrics."""
        path = self.out / "sweep_input.csv"
        table.to_csv(path, index=False)
        mlflow.log_artifact(str(path))
        self.figures(figs)
        ok = table["status"] == "ok"
        self.metrics(
            {
                "sweep_input_max_regret": float(table.loc[ok, "regret"].max()),
                "sweep_input_mean_regret": float(table.loc[ok, "regret"].mean()),
                "sweep_input_points_ok": float(ok.sum()),
                "time_sweep_input_s": seconds,
            }
        )

    def summary(
        self,
        test_error: float,
        programmed: Programmed,
        verified: Verified,
        trust: Trust,
        sweep: pd.DataFrame | None = None,
    ) -> str:
        """What the run found, a few lines on the console (`summary_lines`) and the same as the
        run's description in markdown (tag ``mlflow.note.content``); returns the console text."""
        run = mlflow.get_run(self.run_id)
        rows = summary_lines(
            test_error,
            programmed,
            verified,
            trust,
            run_id=self.run_id,
            run_name=run.info.run_name or "",
            experiment_id=run.info.experiment_id,
            uri=redact_credentials(self.uri),
            noise=self._noise,
            sweep=sweep,
        )
        mlflow.set_tag("mlflow.note.content", summary_markdown(rows))
        text = summary_text(rows)
        log.info("%s", text)
        return text

    def _stopped(self, err: BaseException) -> None:
        """A job that stopped between the program's start and its end (training failed,
        Ctrl-C, an unexpected error): ``programming.json`` says so."""
        args = self._report
        if args is not None and args.get("status") is None and args.get("verified") is None:
            interrupted = isinstance(err, KeyboardInterrupt)
            args.update(
                status="interrupted" if interrupted else "failed",
                reason=f"{type(err).__name__}: {err}"[:5000],
            )

    def _write_programming(self) -> None:
        if self._report is not None:
            mlflow.log_dict(programming_report(**self._report), "programming.json")


#: where ``mlflow ui`` serves by default
UI_ADDRESS = "http://127.0.0.1:5000"


#: MLflow 3's UI opens in its GenAI view (a "send your first trace" page) unless told otherwise
UI_VIEW = "?workflowType=machine_learning"


def ui_links(uri: str, experiment_id: str, run_id: str) -> tuple[str | None, str]:
    """The command that serves the store ``uri`` in the MLflow UI (None for a tracking
    server, which serves itself) and the run's address in that UI."""
    server = uri.startswith(("http://", "https://"))
    base = uri.rstrip("/") if server else UI_ADDRESS
    command = None if server else f"mlflow ui --backend-store-uri {uri}"
    return command, f"{base}/#/experiments/{experiment_id}/runs/{run_id}{UI_VIEW}"


def _vector(u: Any) -> str:
    return str(np.round(np.asarray(u, float), 4).tolist())


def summary_lines(
    test_error: float,
    programmed: Programmed,
    verified: Verified,
    trust: Trust,
    *,
    run_id: str,
    run_name: str,
    experiment_id: str,
    uri: str,
    noise: str | None = None,
    sweep: pd.DataFrame | None = None,
) -> list[tuple[str, str]]:
    """The end-of-run summary as (label, text) rows: status, test error (``noise``: what
    noise the training data carry; the test trajectories are noise-free), u* (at a vertex or on
    bounds), predicted vs true objective (ensembles: the members' interval), regret, trust
    (`Trust` verdict and reasons, e.g. u* outside the training inputs' hull; relift gap),
    plausibility of the predicted steady state, the run and how to open it."""
    p, v, s = programmed.result, verified, programmed.solution
    where = []
    if p.at_vertex:
        where.append("a vertex of the input box")
    elif p.active_bounds:
        where.append(f"on the bounds {', '.join(map(str, p.active_bounds))}")
    objective = f"predicted {p.j_pred:.5g}, true {v.j_star:.5g}"
    if programmed.robust is not None:
        lo, hi = programmed.robust.interval
        objective += f" (members' interval [{lo:.5g}, {hi:.5g}])"
    trust_text = trust.tag()
    if s.get("relift_gap") is not None:
        trust_text += f"; relift gap {float(s['relift_gap']):.2g}"
    flags = programmed.plausibility or {}
    bad = [f"{k.replace('_', ' ')}: {', '.join(n)}" for k, n in flags.items() if n]
    plausible = "; ".join(bad) if bad else "ok (no negative or out-of-bounds predicted state)"
    if programmed.plausibility is None:
        plausible = "not checked"
    command, url = ui_links(uri, experiment_id, run_id)
    tested = "test trajectories"
    if noise:
        tested = f"noise-free test trajectories; {noise}"
    state = f"finished, program {v.status}"
    optimum = f"true optimum {v.optimum.value:.5g} at {_vector(v.optimum.u)}"
    regret = f"{v.regret:.3%} ({optimum})"
    if v.status == "unstable":
        regret = (
            f"none: the true system stops at an unstable equilibrium {_vector(v.x_true)} under "
            f"u* (largest real eigenvalue part {v.max_real_eig:.3g}) ({optimum})"
        )
    elif v.status == "multistable" and v.steady_states:
        found = ", ".join(f"{_vector(s['x'])} ({s['regret']:.3%})" for s in v.steady_states)
        regret += f"; multistable at u*: {len(v.steady_states)} stable steady states {found}"
    rows = [
        ("status", f"{state} ({run_name})" if run_name else state),
        ("test error", f"{test_error:.2%} (mean multi-step relative error, {tested})"),
        ("u*", _vector(p.u_star) + (f" ({'; '.join(where)})" if where else "")),
        ("objective", objective),
        ("regret", regret),
        *spec_rows(v, sweep),
        ("trust", trust_text),
        ("plausibility", plausible),
        ("run", f"{run_id} in {uri}"),
    ]
    if command is not None:
        rows.append(("open", command))
    rows.append(("url", url))
    return rows


def spec_metrics(verified: Verified) -> dict[str, float]:
    """The spec's check on the true system at u* as metrics: each state bound's true slack
    (``constraint<k>_slack_true``), all satisfied (1 / 0), the input cost and net objective."""
    r = verified.spec
    if r is None:
        return {}
    out = {
        f"constraint{k}_slack_true": c["slack_true"]
        for k, c in enumerate(r["constraints_at_u_star"])
    }
    if r["constraints_at_u_star"]:
        out["constraints_satisfied"] = float(r["constraints_satisfied"])
    if r["input_cost"] is not None:
        out["true_net_objective_at_u_star"] = r["net_objective_at_u_star"]
        out["true_net_optimum_value"] = r["net_true_optimum"]
    return out


def spec_rows(verified: Verified, sweep: pd.DataFrame | None) -> list[tuple[str, str]]:
    """Summary rows for the spec (constraints at u* on the true system, the input cost, the
    fixed inputs) and the sweep, where set."""
    rows, r = [], verified.spec
    if r is not None:
        for c in r["constraints_at_u_star"]:
            verdict = "satisfied" if c["satisfied"] else "VIOLATED"
            rows.append(
                (
                    "constraint",
                    f"{c['constraint']}: {verdict} on the true system at u* (true "
                    f"{c['true']:.5g}, slack {c['slack_true']:.3g}; predicted slack "
                    f"{c['slack_predicted']:.3g})",
                )
            )
        if r["input_cost"] is not None:
            rows.append(
                (
                    "input cost",
                    f"w = {r['input_cost']}: w.u* = {r['input_cost_at_u_star']:.5g}, net "
                    f"objective {r['net_objective_at_u_star']:.5g} (true best "
                    f"{r['net_true_optimum']:.5g}; the regret is of the net objective)",
                )
            )
        if r["fixed_inputs"]:
            rows.append(("fixed inputs", str(r["fixed_inputs"])))
    if sweep is not None:
        ok = sweep["status"] == "ok"
        worst = sweep.loc[ok, "regret"].max() if ok.any() else float("nan")
        rows.append(
            (
                "sweep",
                f"{sweep.columns[0]} over {len(sweep)} values: {int(ok.sum())} verified, "
                f"regret at most {worst:.3%}, mean {sweep.loc[ok, 'regret'].mean():.3%} "
                "(sweep_input.csv, figures/sweep_input.png)",
            )
        )
    return rows


def summary_text(rows: list[tuple[str, str]]) -> str:
    """The summary rows as aligned console lines under a heading."""
    width = max(len(k) for k, _ in rows)
    return "\n".join(["run summary", *(f"  {k:<{width}}  {t}" for k, t in rows)])


def summary_markdown(rows: list[tuple[str, str]]) -> str:
    """The summary rows as a markdown list (the run's description in the MLflow UI)."""
    out = ["**ssprog run summary**", ""]
    for k, t in rows:
        text = f"`{t}`" if k == "open" else f"[{t}]({t})" if k == "url" else t
        out.append(f"- **{k}**: {text}")
    return "\n".join(out)


def _log_pyfunc(model_path: Path, fitted: Fitted, system: System) -> None:
    """Log the model as an MLflow pyfunc (models from code) with a declared signature (float
    inputs, integer ``case`` / ``step`` outputs, ``n_steps``). The ssprog source goes into the
    model (``code/ssprog``), so serving it installs only pinned third-party packages, never one
    named ssprog from an index."""
    import shutil
    import tempfile
    from importlib.metadata import version

    import pandas as pd
    from mlflow.models import ModelSignature
    from mlflow.types import ColSpec, ParamSchema, ParamSpec, Schema

    import ssprog
    from ssprog import mlflow_model

    states, inputs = list(system.state_names), list(system.input_names)
    u_mid = (system.input_low + system.input_high) / 2
    example = pd.DataFrame([[*system.x0, *u_mid]], columns=[*states, *inputs], dtype=float)
    signature = ModelSignature(
        inputs=Schema([ColSpec("double", c) for c in [*states, *inputs]]),
        outputs=Schema(
            [ColSpec("long", "case"), ColSpec("long", "step")]
            + [ColSpec("double", s) for s in states]
        ),
        params=ParamSchema([ParamSpec("n_steps", "long", mlflow_model.DEFAULT_STEPS)]),
    )
    pins = [f"{p}=={version(p).split('+')[0]}" for p in ("torch", "numpy", "scipy", "pandas")]
    with tempfile.TemporaryDirectory(prefix="ssprog-code-") as tmp:
        code = Path(tmp) / "ssprog"
        shutil.copytree(
            Path(ssprog.__file__).parent,
            code,
            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
        )
        mlflow.pyfunc.log_model(
            name="koopman_model",
            python_model=mlflow_model.__file__,
            signature=signature,
            input_example=example,
            artifacts={"model": str(model_path)},
            code_paths=[str(code)],
            pip_requirements=pins,
        )
