"""Mixed state-input terms: train the four deepDMD forms (none, sep_ux, sep_xu, full) on the
same data and seeds, program x3 (and verify x0, x4) on the true ODE, and tabulate error,
regret and training time per form.

    python experiments/mixed_terms/run.py [--max-time 120] [--seeds 0] [--forms ...]
        [--tracking-uri sqlite:////tmp/mixed/mlflow.db] [--out DIR] [overrides ...]

One MLflow parent run (experiment ``mixed_terms``) holds the table (CSV + markdown), the bar
plot and the verdict on the paper's claim; every job is a nested child run (tag
mlflow.parentRunId) logged by the ordinary pipeline. Extra Hydra overrides apply to all jobs.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mlflow  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

from ssprog.comparison import Parent, compose_job, job_model, parent_run, program_target  # noqa: E402,E501

FORMS = ("none", "sep_ux", "sep_xu", "full")
EXTRA_TARGETS = ("x0", "x4")  # programmed again on each trained model; x3 is the job's own
ACCURATE = 0.05  # the paper reports ~5% 99-step error for its additive model
REGRET_OK = 1e-3


def one_job(form: str, seed: int, args, parent: Parent) -> dict:
    """Train, program and verify one form as a nested child; x0 / x4 programmed on its model."""
    name = f"{form}-seed{seed}"
    overrides = [
        f"model.mixed={form}",
        f"seed={seed}",
        f"torch_threads={args.threads}",
        f"trainer.max_time=00:00:{args.max_time // 60:02d}:{args.max_time % 60:02d}",
        "tracking.log_model=false",
        "trainer.enable_progress_bar=false",
        *args.overrides,
    ]
    row = {"form": form, "seed": seed, "load_avg_1min": os.getloadavg()[0]}
    t0 = time.perf_counter()
    row["status"], child = parent.run_job(overrides, name)
    row["job_s"] = time.perf_counter() - t0
    m = child.data.metrics
    row.update(
        run_id=child.info.run_id,
        train_s=m.get("time_fit_s"),
        epochs=m.get("epochs"),
        test_err=m.get("test_multistep_rel_err"),
        test_err_max=m.get("test_multistep_rel_err_max"),
        test_err_inside_hull=m.get("test_multistep_rel_err_inside_hull"),
        test_err_outside_hull=m.get("test_multistep_rel_err_outside_hull"),
        frac_outside_hull=m.get("test_frac_outside_input_hull"),
        regret_x3=m.get("regret"),
        rho_at_u_star=m.get("spectral_radius_at_u_star"),
        relift_gap=m.get("relift_gap"),
        program_s=m.get("time_program_s"),
    )
    if row["status"] == "ok":
        cfg = compose_job([*overrides, *parent.job_overrides(name)])
        model = job_model(parent.uri, row["run_id"])
        for target in EXTRA_TARGETS:
            try:
                row[f"regret_{target}"] = program_target(cfg, model, target)["regret"]
            except Exception as err:
                row[f"regret_{target}"] = float("nan")
                row["status"] = f"ok; {target}: {type(err).__name__}: {err}"[:160]
    return row


def verdict(table: pd.DataFrame) -> str:
    """The paper's claim "deepDMD is accurate even without mixed terms", against the numbers."""
    g = table.groupby("form")[["test_err", "regret_x3"]].mean()
    if "none" not in g.index:
        return "claim not tested: the additive model (none) was not run"
    if not np.isfinite(g.loc["none", "test_err"]):
        return "claim not testable: the additive model (none) did not finish"
    e0, r0 = g.loc["none", "test_err"], g.loc["none", "regret_x3"]
    mixed = g.drop(index="none")["test_err"].dropna()
    text = (
        f"additive (none): mean 99-step test error {e0:.2%} -> prediction accuracy "
        f"{'HOLDS' if e0 <= ACCURATE else 'DOES NOT HOLD'} at the paper's ~{ACCURATE:.0%}; "
        f"x3 regret {r0:.3%} -> the program's optimum "
        f"{'HOLDS' if r0 <= REGRET_OK else 'DOES NOT HOLD'} (regret <= {REGRET_OK:.1%})"
    )
    if len(mixed):
        best = mixed.idxmin()
        text += (
            f"; best mixed form {best}: {mixed[best]:.2%} "
            f"({e0 / mixed[best]:.1f}x lower error than none at equal training time)"
        )
    return text


def bar_plot(table: pd.DataFrame, path: Path) -> None:
    """Error, regret (x0, x3, x4; 0 drawn at 1e-7) and training time per form."""
    g = table.groupby("form", sort=False)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    panels = [
        (["test_err"], "mean 99-step test error", True),
        (
            [c for c in ("regret_x0", "regret_x3", "regret_x4") if c in table],
            "regret on the true ODE (0 shown at 1e-7)",
            True,
        ),
        (["train_s"], "training time [s] (wall, shared CPUs)", False),
    ]
    x = np.arange(g.ngroups)
    for ax, (cols, title, log) in zip(axes, panels, strict=True):
        width = 0.8 / len(cols)
        for k, col in enumerate(cols):
            mean, std = g[col].mean(), g[col].std().fillna(0)
            vals = mean.clip(lower=1e-7) if log else mean
            pos = x + (k - (len(cols) - 1) / 2) * width
            ax.bar(pos, vals, width, yerr=std, capsize=3, label=col.replace("regret_", ""))
            notes = [f"{val:.2g}" for val in mean]
            if col == "train_s" and "epochs" in table:
                notes = [
                    f"{val:.0f} s, {ep:.0f} ep"
                    for val, ep in zip(mean, g["epochs"].mean(), strict=True)
                ]
            for p, note, h in zip(pos, notes, vals, strict=True):
                ax.text(p, h, note, ha="center", va="bottom", fontsize=7)
        ax.set_xticks(x, list(g.groups))
        if log:
            ax.set_yscale("log")
        if len(cols) > 1:
            ax.legend(fontsize=7)
        ax.set_title(title, fontsize=10)
    fig.suptitle("deepDMD with and without mixed state-input terms (IFFL)")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--max-time", type=int, default=120, help="training seconds per job")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--forms", nargs="+", default=list(FORMS), choices=FORMS)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--tracking-uri", default=None)
    ap.add_argument("--experiment", default="mixed_terms")
    ap.add_argument("--out", type=Path, default=Path("mixed_terms_out"))
    ap.add_argument("overrides", nargs="*", help="Hydra overrides for every job")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    params = {
        "forms": ",".join(args.forms),
        "seeds": str(args.seeds),
        "max_time_s": args.max_time,
        "threads": args.threads,
        "overrides": " ".join(args.overrides),
    }
    with parent_run(args.tracking_uri, args.experiment, "mixed_terms", params) as parent:
        rows = [one_job(f, s, args, parent) for s in args.seeds for f in args.forms]
        with mlflow.start_run(run_id=parent.run_id):  # the table goes into the parent
            table = pd.DataFrame(rows)
            table.to_csv(args.out / "mixed_terms.csv", index=False)
            cols = [
                "form",
                "seed",
                "test_err",
                "test_err_max",
                "test_err_inside_hull",
                "test_err_outside_hull",
                "frac_outside_hull",
                "regret_x3",
                "regret_x0",
                "regret_x4",
                "train_s",
                "epochs",
                "load_avg_1min",
                "rho_at_u_star",
                "relift_gap",
                "status",
            ]
            md = table[[c for c in cols if c in table]].to_markdown(index=False, floatfmt=".4g")
            text = verdict(table)
            (args.out / "mixed_terms.md").write_text(f"{md}\n\n{text}\n")
            bar_plot(table, args.out / "mixed_terms.png")
            for name in ("mixed_terms.csv", "mixed_terms.md"):
                mlflow.log_artifact(str(args.out / name))
            mlflow.log_artifact(str(args.out / "mixed_terms.png"), artifact_path="figures")
            for form, grp in table.groupby("form"):
                mlflow.log_metrics(
                    {
                        f"{form}_{c}": float(grp[c].mean())
                        for c in ("test_err", "regret_x3", "train_s")
                        if c in grp
                    }
                )
            mlflow.set_tag("verdict", text)
            print(md, "\n\n" + text)


if __name__ == "__main__":
    main()
