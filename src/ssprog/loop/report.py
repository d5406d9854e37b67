"""The loop's table (``loop/rounds.csv`` / ``.md``), its figure
(``figures/regret_vs_experiments.png``) and the parent's stop tags."""

from __future__ import annotations

import math
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

from mlflow.entities import Run
from mlflow.tracking import MlflowClient

from ssprog.loop.runs import STOP_TAG

COLUMNS = {
    "regret": "regret",
    "ss_err": "steady_state_rel_err_at_u_star",
    "width": "u_star_interval_rel_width",
    "n_experiments": "loop_n_experiments",
    "n_train": "loop_n_train",
}


@dataclass(frozen=True)
class Row:
    """One round: its data sizes, the job's regret, steady-state error (all states), interval
    width and the model's relative error in the objective at u* (``obj_err``)."""

    round: int
    n_experiments: int
    n_train: int
    regret: float
    ss_err: float
    width: float
    u_star: str
    run_id: str
    obj_err: float = math.nan


def objective_error(predicted: float, true: float) -> float:
    """|predicted - true| / |true| (NaN where either is missing or the true value is 0)."""
    if not (math.isfinite(predicted) and math.isfinite(true)) or true == 0:
        return math.nan
    return abs(predicted - true) / abs(true)


def row_of(run: Run, round_: int) -> Row:
    """The row of a round's FINISHED job run (missing metrics as NaN)."""
    m = run.data.metrics
    get = {k: m.get(name, math.nan) for k, name in COLUMNS.items()}
    u = [m[f"u_star_{i}"] for i in range(16) if f"u_star_{i}" in m]
    return Row(
        round_,
        int(get["n_experiments"]) if math.isfinite(get["n_experiments"]) else -1,
        int(get["n_train"]) if math.isfinite(get["n_train"]) else -1,
        get["regret"],
        get["ss_err"],
        get["width"],
        "(" + ", ".join(f"{x:.4g}" for x in u) + ")",
        run.info.run_id,
        objective_error(
            m.get("predicted_objective", math.nan), m.get("true_objective_at_u_star", math.nan)
        ),
    )


def markdown(rows: list[Row]) -> str:
    """The rows as a markdown table."""
    head = (
        "| round | experiments | n_train | regret | objective error at u* | ss err at u* | "
        "interval width | u* |"
    )
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r.round} | {r.n_experiments} | {r.n_train} | {r.regret:.4%} | "
            f"{r.obj_err:.3%} | {r.ss_err:.3%} | {r.width:.3%} | {r.u_star} |"
        )
    return "\n".join(lines) + "\n"


def figure(rows: list[Row], path: Path) -> None:
    """Regret, and the model's errors at u* (objective, all states), against the experiments
    added."""
    from ssprog.plotting import plt

    n = [r.n_experiments for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5), layout="constrained")
    panels = (
        (ax[0], {"regret": [r.regret for r in rows]}, "regret of u* on the true system"),
        (
            ax[1],
            {
                "objective": [r.obj_err for r in rows],
                "all states": [r.ss_err for r in rows],
            },
            "model's relative error at u*",
        ),
    )
    for a, curves, name in panels:
        for label, vals in curves.items():
            a.plot(n, [max(v, 1e-6) for v in vals], "o-", label=label)
        a.set_yscale("log")
        a.set_xlabel("experiments added")
        a.set_ylabel("log scale, floor 1e-6")
        a.set_title(name)
    ax[1].legend()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def finish(client: MlflowClient, parent: str, rows: list[Row], stop: str) -> None:
    """The parent's table, figure, stop reason and rounds used; the parent ends FINISHED."""
    import pandas as pd

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        pd.DataFrame([asdict(r) for r in rows]).to_csv(out / "rounds.csv", index=False)
        (out / "rounds.md").write_text(markdown(rows))
        client.log_artifact(parent, str(out / "rounds.csv"), "loop")
        client.log_artifact(parent, str(out / "rounds.md"), "loop")
        if rows:
            figure(rows, out / "regret_vs_experiments.png")
            client.log_artifact(parent, str(out / "regret_vs_experiments.png"), "figures")
    client.set_tag(parent, STOP_TAG, stop)
    client.set_tag(parent, "loop_rounds", str(len(rows)))
    client.log_metric(parent, "loop_rounds", len(rows))
    if rows and math.isfinite(rows[-1].regret):
        client.log_metric(parent, "loop_final_regret", rows[-1].regret)
    error = client.get_run(parent).data.tags.get("error")
    if error is not None:  # an earlier call was interrupted: kept as previous_error
        client.set_tag(parent, "previous_error", error)
        client.delete_tag(parent, "error")
    client.set_terminated(parent, "FINISHED")
