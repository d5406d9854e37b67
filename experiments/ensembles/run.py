"""Ensembles and the robust program over seeds: one job per seed with ``model.ensemble=K``, the
robust u*'s regret against every member's own u* (member 0 is the single model of that seed),
the members' predicted interval, its calibration on the true ODE and the ``u_star_trust`` tag.

    python experiments/ensembles/run.py [--seeds 0 1 2 3 4] [--members 5] [--rule lcb]
        [--tracking-uri sqlite:////tmp/ens/mlflow.db] [--out DIR] [overrides ...]

One MLflow parent run (experiment ``ensembles``) holds the table (CSV + markdown) and the
figure; every job is a nested child run logged by the ordinary pipeline.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mlflow  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ssprog.comparison import Parent, parent_run  # noqa: E402


def one_job(seed: int, args: argparse.Namespace, parent: Parent) -> dict:
    """One ensemble job as a nested child; its robust and member regrets."""
    overrides = [
        f"seed={seed}",
        f"model.ensemble={args.members}",
        f"program.robust={args.rule}",
        f"program.kappa={args.kappa}",
        "tracking.log_model=false",
        "trainer.enable_progress_bar=false",
        *args.overrides,
    ]
    t0 = time.perf_counter()
    status, child = parent.run_job(overrides, f"{args.rule}-K{args.members}-seed{seed}")
    m, k = child.data.metrics, args.members
    members = [m.get(f"member{j}_regret", np.nan) for j in range(k)]
    return {
        "seed": seed,
        "status": status,
        "job_s": time.perf_counter() - t0,
        "test_err_mean_prediction": m.get("test_multistep_rel_err"),
        "test_err_member0": m.get("member0_test_multistep_rel_err"),
        "regret_robust": m.get("regret"),
        "regret_member0": members[0],
        "regret_median_member": m.get("median_member_regret"),
        "regret_worst_member": float(np.nanmax(members)),
        "u_star": [m.get("u_star_0"), m.get("u_star_1")],
        "interval_rel_width": m.get("u_star_interval_rel_width"),
        "members_agree": m.get("u_star_members_agree"),
        "calibration": m.get("calibration_interval_coverage"),
        "trust": child.data.tags.get("u_star_trust"),
        "fit_s": m.get("time_fit_s"),
        "run_id": child.info.run_id,
    }


def figure(df: pd.DataFrame) -> plt.Figure:
    """Regret per seed: the robust u*, the single model (member 0) and the median member."""
    fig, ax = plt.subplots(figsize=(7, 3.8), constrained_layout=True)
    x = np.arange(len(df))
    for off, col, label in (
        (-0.27, "regret_member0", "one model (member 0)"),
        (0.0, "regret_median_member", "median member"),
        (0.27, "regret_robust", "robust u* (ensemble)"),
    ):
        ax.bar(x + off, 100 * df[col].to_numpy(float), width=0.25, label=label)
    ax.set(
        xticks=x,
        xticklabels=[f"seed {s}" for s in df.seed],
        ylabel="regret (%)",
        yscale="symlog",
        title="true regret of u* per seed",
    )
    ax.legend(fontsize=8)
    return fig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--members", type=int, default=5)
    ap.add_argument("--rule", default="lcb")
    ap.add_argument("--kappa", type=float, default=1.0)
    ap.add_argument("--tracking-uri", default=None)
    ap.add_argument("--out", default="ensembles_out")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with parent_run(
        args.tracking_uri, "ensembles", f"{args.rule}-K{args.members}", params=vars(args)
    ) as parent:
        df = pd.DataFrame([one_job(s, args, parent) for s in args.seeds])
        df.to_csv(out / "ensembles.csv", index=False)
        (out / "ensembles.md").write_text(df.drop(columns=["run_id"]).to_markdown(index=False))
        figure(df).savefig(out / "regret_by_seed.png", dpi=130)
        for name in ("ensembles.csv", "ensembles.md", "regret_by_seed.png"):
            mlflow.MlflowClient(parent.uri).log_artifact(parent.run_id, str(out / name))
    print(df.drop(columns=["run_id", "u_star"]).to_string(index=False))


if __name__ == "__main__":
    main()
