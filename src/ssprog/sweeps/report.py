"""The sweep report, built from the MLflow store alone: a table of the children (CSV and
markdown), a figure per swept parameter and the best child, logged to the parent run."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
from mlflow.entities import Run
from mlflow.tracking import MlflowClient

from ssprog.sweeps import tags as T
from ssprog.sweeps.figures import metrics_vs_param_figure
from ssprog.sweeps.parent import children

TEST_METRIC = "test_multistep_rel_err"
REGRET = "regret"
#: rank by regret where the children verified u* on the true ODE, else by the test error
AUTO = "auto"
DEFAULT_METRIC = AUTO
#: plotted against every swept parameter: test error, regret, training time
MAIN_METRICS = ("test_multistep_rel_err", "regret", "time_fit_s")
TABLE_METRICS = (
    "test_multistep_rel_err",
    "val_final_multistep_rel_err",
    "best_val_multistep_rel_err",
    "regret",
    "time_fit_s",
    "time_total_s",
)


@dataclass
class SweepReport:
    """A built report: the table, its best row and the markdown text."""

    title: str
    table: pd.DataFrame
    swept: list[str]
    metric: str
    direction: str
    best: pd.Series | None
    markdown: str
    files: list[Path] = field(default_factory=list)


def children_table(runs: list[Run], swept: list[str]) -> pd.DataFrame:
    """One row per run: ids, status, the swept values (from its overrides), main metrics."""
    rows = []
    for r in runs:
        tags, overrides = r.data.tags, json.loads(r.data.tags.get(T.OVERRIDES, "[]"))
        values = T.override_values(overrides)
        row = {
            "run_id": r.info.run_id,
            "run_name": r.info.run_name,
            "status": r.info.status,
            "job": tags.get(T.JOB_NUM, tags.get(T.TRIAL, "")),
            "model_from": tags.get(T.REUSED, ""),
            **{k: values.get(k, r.data.params.get(k)) for k in swept},
            **{m: r.data.metrics.get(m, math.nan) for m in TABLE_METRICS},
            "overrides": " ".join(overrides),
            "error": tags.get("error", "")[:200],
        }
        rows.append(row)
    cols = ["run_id", "run_name", "status", "job", *swept, *TABLE_METRICS]
    cols += ["model_from", "overrides", "error"]
    table = pd.DataFrame(rows, columns=cols)
    for k in swept:
        try:
            table[k] = pd.to_numeric(table[k])
        except (ValueError, TypeError):
            table[k] = table[k].astype(str)
    return table


def resolve_metric(table: pd.DataFrame, metric: str | None = DEFAULT_METRIC) -> str:
    """The metric that ranks ``table``: ``metric``, or for ``auto`` (or none) ``regret`` where a
    FINISHED child verified u* (a finite regret), else the test error."""
    if metric and metric != AUTO:
        return metric
    done = table[table["status"] == "FINISHED"]
    return REGRET if REGRET in done and done[REGRET].map(_finite).any() else TEST_METRIC


def best_row(table: pd.DataFrame, metric: str, direction: str = "minimize") -> pd.Series | None:
    """The FINISHED child with the best finite ``metric``."""
    if metric not in table:
        return None
    ok = table[(table["status"] == "FINISHED") & table[metric].map(_finite)]
    if ok.empty:
        return None
    idx = ok[metric].idxmin() if direction == "minimize" else ok[metric].idxmax()
    return ok.loc[idx]


def _finite(v) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def build_report(
    title: str,
    runs: list[Run],
    swept: list[str],
    metric: str | None = DEFAULT_METRIC,
    direction: str = "minimize",
    header: str = "",
) -> SweepReport:
    """Table, best child (by `resolve_metric`) and markdown for ``runs``."""
    table = children_table(runs, swept)
    metric = resolve_metric(table, metric)
    if metric not in table:
        table[metric] = [r.data.metrics.get(metric, math.nan) for r in runs]
    best = best_row(table, metric, direction)
    counts = ", ".join(f"{n} {s}" for s, n in table["status"].value_counts().items())
    lines = [
        f"# {title}",
        "",
        header,
        f"{len(table)} runs: {counts or 'none'}  ",
        f"swept: {', '.join(swept) or '(nothing)'}  ",
    ]
    if best is not None:
        point = " ".join(f"{k}={best[k]}" for k in swept)
        also = "; ".join(
            f"{m} {best[m]:.6g}" for m in (REGRET, TEST_METRIC) if m != metric and _finite(best[m])
        )
        lines.append(
            f"best ({'min' if direction == 'minimize' else 'max'} {metric}): "
            f"`{best['run_name']}` (`{best['run_id']}`) = {best[metric]:.6g}"
            f"{' (' + also + ')' if also else ''}{' at ' + point if point else ''}  "
        )
    else:
        lines.append(f"best: none (no FINISHED run with a finite {metric})")
    shown = table.drop(columns=["overrides"]) if swept else table
    lines += ["", shown.to_markdown(index=False, floatfmt=".4g"), ""]
    return SweepReport(title, table, swept, metric, direction, best, "\n".join(lines))


def write_report(report: SweepReport, out_dir: Path) -> list[Path]:
    """children.csv, children.md and figures/sweep_<key>.png under ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    files = [out_dir / "children.csv", out_dir / "children.md"]
    report.table.to_csv(files[0], index=False)
    files[1].write_text(report.markdown)
    metrics = [
        m for m in dict.fromkeys([report.metric, *MAIN_METRICS]) if report.table[m].notna().any()
    ]
    for key in report.swept:
        if not metrics:
            break
        fig = metrics_vs_param_figure(report.table, key, metrics)
        path = out_dir / "figures" / f"sweep_{key.replace('/', '_')}.png"
        path.parent.mkdir(exist_ok=True)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    report.files = files
    return files


def log_report(client: MlflowClient, parent_id: str, report: SweepReport) -> None:
    """Attach a written report to the parent run: artifacts (report/, figures/), the table as an
    MLflow table, the best child as tags and metrics, the markdown as the run's description."""
    for f in report.files:
        client.log_artifact(parent_id, str(f), "figures" if f.suffix == ".png" else "report")
    client.log_table(parent_id, report.table.fillna("").astype(str), "report/children.json")
    counts = report.table["status"].value_counts()
    metrics = {
        "n_children": len(report.table),
        "n_finished": int(counts.get("FINISHED", 0)),
        "n_failed": int(counts.get("FAILED", 0)),
    }
    tags = {"mlflow.note.content": report.markdown[:60000], "best_ranked_by": report.metric}
    if report.best is not None:
        tags.update(best_run_id=report.best["run_id"], best_run_name=report.best["run_name"])
        metrics.update(
            {
                f"best_{m}": float(report.best[m])
                for m in dict.fromkeys([*TABLE_METRICS, report.metric])
                if _finite(report.best[m])
            }
        )
    for k, v in metrics.items():
        client.log_metric(parent_id, k, v)
    for k, v in tags.items():
        client.set_tag(parent_id, k, v)


def report_parent(
    client: MlflowClient,
    parent_id: str,
    out_dir: Path,
    metric: str | None = None,
    direction: str | None = None,
    log: bool = True,
) -> SweepReport:
    """Rebuild the report of a sweep/search parent run from the store; optionally log it."""
    parent = client.get_run(parent_id)
    ptags = parent.data.tags
    metric = metric or ptags.get(T.METRIC, DEFAULT_METRIC)
    direction = direction or ptags.get(T.DIRECTION, "minimize")
    swept = json.loads(ptags.get(T.SWEPT, "[]"))
    runs = children(client, parent)
    exp = client.get_experiment(parent.info.experiment_id)
    report = build_report(
        f"{ptags.get(T.KIND, 'sweep')} report: {parent.info.run_name}",
        runs,
        swept,
        metric,
        direction,
        header=f"parent run `{parent_id}` in experiment `{exp.name}`  ",
    )
    write_report(report, out_dir)
    if log:
        log_report(client, parent_id, report)
    return report
