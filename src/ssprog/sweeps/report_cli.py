"""``ssprog-report EXPERIMENT_OR_RUN``: rebuild a sweep/search report from the MLflow store alone.

A run id names a sweep or search parent (its report is rebuilt and logged to it again); an
experiment name or id picks its most recent parent, or, when it has none, compares all its
plain runs (varying params as the swept keys; written locally only)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from ssprog.sweeps import tags as T
from ssprog.sweeps.parent import latest_parent, top_level_runs
from ssprog.sweeps.report import (
    DEFAULT_METRIC,
    SweepReport,
    build_report,
    report_parent,
    write_report,
)
from ssprog.tracking import resolve_tracking_uri

NOT_COMPARED = ("tracking.", "resume", "search")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ssprog-report", description=__doc__.splitlines()[0])
    p.add_argument(
        "target",
        metavar="EXPERIMENT_OR_RUN",
        help="a sweep/search parent run id, or an experiment name or id",
    )
    p.add_argument(
        "--tracking-uri",
        default=None,
        help="MLflow store (default: $MLFLOW_TRACKING_URI, else ./mlflow.db)",
    )
    p.add_argument(
        "--metric",
        default=None,
        help="metric ranking the runs (default: the parent's report.metric, else regret where "
        "the runs verified u*, else test_multistep_rel_err)",
    )
    p.add_argument("--direction", choices=("minimize", "maximize"), default=None)
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (default: ./ssprog-report-<id>)"
    )
    p.add_argument("--no-log", action="store_true", help="do not log the report to the parent")
    return p


def _varying_params(runs) -> list[str]:
    keys = sorted({k for r in runs for k in r.data.params})
    return [
        k
        for k in keys
        if not k.startswith(NOT_COMPARED) and len({r.data.params.get(k) for r in runs}) > 1
    ]


def _experiment(client: MlflowClient, target: str):
    exp = client.get_experiment_by_name(target)
    if exp is None and target.isdigit():
        try:
            exp = client.get_experiment(target)
        except MlflowException:
            exp = None
    return exp


def run_report(
    target: str,
    uri: str,
    metric: str | None = None,
    direction: str | None = None,
    out: Path | None = None,
    log: bool = True,
) -> SweepReport:
    """Resolve ``target`` in the store at ``uri`` and build (and write) its report."""
    client = MlflowClient(uri)
    try:
        run = client.get_run(target)
    except MlflowException:
        run = None
    if run is not None:
        if T.KIND not in run.data.tags:
            raise LookupError(f"run {target} is not a sweep or search parent run")
        return report_parent(
            client, target, out or Path(f"ssprog-report-{target[:8]}"), metric, direction, log
        )
    exp = _experiment(client, target)
    if exp is None:
        raise LookupError(f"no run or experiment {target!r} in {uri}")
    parent = latest_parent(client, exp.experiment_id)
    if parent is not None:
        print(
            f"ssprog-report: latest parent run of experiment {exp.name!r}: "
            f"{parent.info.run_id} ({parent.info.run_name})",
            file=sys.stderr,
        )
        return report_parent(
            client,
            parent.info.run_id,
            out or Path(f"ssprog-report-{parent.info.run_id[:8]}"),
            metric,
            direction,
            log,
        )
    runs = top_level_runs(client, exp.experiment_id)
    swept = _varying_params(runs)
    report = build_report(
        f"experiment report: {exp.name}",
        runs,
        swept,
        metric or DEFAULT_METRIC,
        direction or "minimize",
        header=f"all {len(runs)} runs of experiment `{exp.name}`; swept = "
        f"params that differ: {json.dumps(swept)}  ",
    )
    write_report(report, out or Path(f"ssprog-report-{exp.name}"))
    return report


def main(argv: list[str] | None = None) -> None:
    """Console entry point."""
    args = _parser().parse_args(argv)
    uri = resolve_tracking_uri(args.tracking_uri)
    if uri.startswith("sqlite:///") and not Path(uri[len("sqlite:///") :]).is_file():
        print(f"ssprog-report: error: --tracking-uri: no MLflow store at {uri}", file=sys.stderr)
        raise SystemExit(2)
    try:
        report = run_report(
            args.target, uri, args.metric, args.direction, args.out, not args.no_log
        )
    except LookupError as err:
        print(f"ssprog-report: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    print(report.markdown)
    print(f"written: {', '.join(str(f) for f in report.files)}", file=sys.stderr)


if __name__ == "__main__":
    main()
