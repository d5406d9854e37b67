"""Baselines side by side: DMDc, EDMDc with four dictionaries, bilinear EDMDc (two generic
dictionaries and a Hill one) and deepDMD (additive and sep_ux) fitted on the same data and
seed through the ordinary pipeline, each programmed for x3 (the job's target) and again for x0
and x4, verified on the true ODE.

    python experiments/baselines/run.py [--out DIR] [--tracking-uri URI] [--seed 0]
        [--deepdmd-max-time 120] [--models dmdc edmdc_rbf ...] [overrides ...]

Run it outside the repository (it writes mlflow.db and mlartifacts/ where --tracking-uri
points, default the current directory). One MLflow parent run (experiment ``baselines``)
holds the table (CSV + markdown) and the figures; every model is a nested child run (tag
mlflow.parentRunId) with its regrets for the other targets added as metrics.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

from ssprog.comparison import compose_job, job_model, parent_run, program_target  # noqa: E402

MODELS = {
    "dmdc": ["model=dmdc"],
    "edmdc_monomials": ["model=edmdc"],
    "edmdc_hermite": ["model=edmdc_hermite"],
    "edmdc_rbf": ["model=edmdc_rbf"],
    "edmdc_univariate": ["model=edmdc_univariate"],
    "edmdc_bilinear": ["model=edmdc_bilinear"],
    "edmdc_bilinear_univariate": ["model=edmdc_bilinear_univariate"],
    "edmdc_bilinear_hill": ["model=edmdc_bilinear_hill"],
    "deepdmd": ["model=deepdmd"],
    "deepdmd_sep_ux": ["experiment=sep_ux"],  # model.mixed=sep_ux + its training settings
    # not in the default set: their data differ (20 extra unforced trajectories, another split)
    "dmdc_unforced_data": ["model=dmdc", "dataset.generator.n_unforced=20"],
    "dmdc_two_stage": ["model=dmdc", "model.two_stage=true", "dataset.generator.n_unforced=20"],
}
DEFAULT_MODELS = [name for name in MODELS if "n_unforced" not in " ".join(MODELS[name])]
TARGETS = ("x0", "x3", "x4")
JOB_TARGET = "x3"
COLUMNS = [
    "model",
    "test_err",
    "test_err_max",
    *(f"regret_{t}" for t in TARGETS),
    "u_star_x3",
    "fit_s",
    "Kx_rho",
    "rho_at_u_star",
    "n_lift_x",
    "status",
]


def one_model(name: str, parent, args) -> dict:
    """Fit, evaluate and program one model; its regrets for the other targets go to its run."""
    overrides = [
        *MODELS[name],
        f"seed={args.seed}",
        "torch_threads=1",
        f"program.target={JOB_TARGET}",
        *args.overrides,
    ]
    if name.startswith("deepdmd"):
        s = args.deepdmd_max_time
        overrides += [
            f"trainer.max_time=00:00:{s // 60:02d}:{s % 60:02d}",
            "trainer.enable_progress_bar=false",
        ]
    t0 = time.perf_counter()
    status, child = parent.run_job(overrides, name)
    m = child.data.metrics
    row = {
        "model": name,
        "status": status,
        "run_id": child.info.run_id,
        "job_s": time.perf_counter() - t0,
        "test_err": m.get("test_multistep_rel_err"),
        "test_err_max": m.get("test_multistep_rel_err_max"),
        "fit_s": m.get("time_fit_s"),
        "Kx_rho": m.get("Kx_spectral_radius", m.get("fit_Kx_spectral_radius")),
        "rho_at_u_star": m.get("spectral_radius_at_u_star"),
        "n_lift_x": m.get("n_lift_x"),
        f"regret_{JOB_TARGET}": m.get("regret"),
        "u_star_x3": [round(m[f"u_star_{j}"], 3) for j in range(2) if f"u_star_{j}" in m],
    }
    if status != "ok":
        return row
    cfg, model = compose_job(overrides), job_model(parent.uri, child.info.run_id)
    for target in TARGETS:
        try:
            res = program_target(cfg, model, target)
        except Exception as err:
            row["status"] = f"ok; {target}: {type(err).__name__}: {err}"[:200]
            continue
        parent.client.log_metric(child.info.run_id, f"regret_{target}", res["regret"])
        if target == JOB_TARGET:  # the pipeline's own number, recomputed: must agree
            row["x3_recheck_gap"] = abs(res["regret"] - row[f"regret_{JOB_TARGET}"])
        row[f"regret_{target}"] = res["regret"]
    return row


def figures(table: pd.DataFrame, out: Path) -> list[Path]:
    """Bar charts: test error, regret per target, fit time, spectral radius."""
    t = table.set_index("model")
    paths = []
    specs = [
        ("error.png", ["test_err"], "mean 99-step relative test error", True),
        (
            "regret.png",
            [f"regret_{x}" for x in TARGETS],
            "regret on the true ODE (0 drawn at 1e-6)",
            True,
        ),
        ("fit_time.png", ["fit_s"], "fit time [s] (shared CPU)", True),
        ("spectral_radius.png", ["Kx_rho", "rho_at_u_star"], "spectral radius", False),
    ]
    for fname, cols, title, log in specs:
        data = t[cols].apply(pd.to_numeric, errors="coerce")
        fig, ax = plt.subplots(figsize=(8, 3.8))
        (data.clip(lower=1e-6) if log else data).plot.bar(ax=ax, logy=log, rot=30, width=0.8)
        if fname == "spectral_radius.png":
            ax.axhline(1.0, color="k", lw=0.8, ls="--")
            ax.set_ylim(min(0.8, float(data.min().min()) - 0.05), 1.05)
        ax.set_title(title)
        ax.set_xlabel("")
        fig.tight_layout()
        paths.append(out / fname)
        fig.savefig(paths[-1], dpi=130)
        plt.close(fig)
    return paths


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--out", type=Path, default=Path("baselines_out"))
    ap.add_argument("--tracking-uri", default=None)
    ap.add_argument("--experiment", default="baselines")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--deepdmd-max-time",
        type=int,
        default=120,
        help="training seconds per deepDMD job (a shortened budget)",
    )
    ap.add_argument("--models", nargs="+", default=DEFAULT_MODELS, choices=list(MODELS))
    ap.add_argument("overrides", nargs="*", help="Hydra overrides for every job")
    args = ap.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    params = {
        "models": ",".join(args.models),
        "seed": args.seed,
        "deepdmd_max_time_s": args.deepdmd_max_time,
        "overrides": " ".join(args.overrides),
    }
    with parent_run(args.tracking_uri, args.experiment, "baselines", params) as parent:
        rows = [one_model(name, parent, args) for name in args.models]
        table = pd.DataFrame(rows)
        table.to_csv(args.out / "baselines.csv", index=False)
        md = table[[c for c in COLUMNS if c in table]].to_markdown(index=False, floatfmt=".4g")
        (args.out / "baselines.md").write_text(md + "\n")
        for name in ("baselines.csv", "baselines.md"):
            parent.client.log_artifact(parent.run_id, str(args.out / name))
        for path in figures(table, args.out):
            parent.client.log_artifact(parent.run_id, str(path), artifact_path="figures")
        for row in rows:
            for key in ("test_err", *(f"regret_{t}" for t in TARGETS), "fit_s"):
                if isinstance(row.get(key), float):
                    parent.client.log_metric(parent.run_id, f"{row['model']}_{key}", row[key])
        print(md)


if __name__ == "__main__":
    main()
