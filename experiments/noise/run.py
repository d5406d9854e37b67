"""Noisy measurements: the default deepDMD, bilinear deepDMD (``experiment=sep_ux``) and the
best EDMDc on the IFFL (``model=edmdc_bilinear_hill``, experiments/baselines) trained on data
with Gaussian measurement noise (``dataset.noise``, relative to each state's std over the
dataset) on the training / validation states; the test error is against the noise-free test
trajectories and the x3 regret against the true optimum on the true ODE.

    python experiments/noise/run.py [--models deepdmd edmdc_bilinear_hill sep_ux]
        [--levels 0 0.01 0.02 0.05 0.1] [--seeds 0] [--tracking-uri sqlite:////tmp/n/mlflow.db]
        [--out DIR] [--report-only] [overrides ...]

Every job runs through the ordinary pipeline (`ssprog.comparison.Parent.run_job`) as a nested
child of one parent run (experiment ``noise``) per call. Rows are merged into ``DIR/noise.csv``
by (model, noise, seed), so the models can be run in separate calls; each call rewrites
``noise.md`` and ``noise.png`` (test error and regret vs noise, one line per model) from the
whole CSV and logs them to its parent run. ``--report-only`` redraws them without running
(with ``--tracking-uri``: every row's numbers read again from its run).
"""

from __future__ import annotations

import argparse
import ast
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

from ssprog.comparison import Parent, job_model, parent_run  # noqa: E402
from ssprog.programming.steady_state import SteadyStateMap  # noqa: E402

MODELS = {
    "deepdmd": ["model=deepdmd"],
    "edmdc_bilinear_hill": ["model=edmdc_bilinear_hill"],  # the best EDMDc on the IFFL
    "sep_ux": ["experiment=sep_ux"],  # bilinear deepDMD with its training settings
}
LEVELS = (0.0, 0.01, 0.02, 0.05, 0.1)
KEY = ["model", "noise", "seed"]
COLUMNS = [
    *KEY,
    "test_err",
    "test_err_median",
    "test_err_inside_hull",
    "val_err",
    "regret",
    "u_star",
    "box_rho_max",
    "fit_s",
    "status",
]
#: table column -> the job's metric (``test``: the noise-free test trajectories)
METRICS = {
    "test_err": "test_multistep_rel_err",
    "test_err_median": "test_multistep_rel_err_median",
    "test_err_max": "test_multistep_rel_err_max",
    "test_err_inside_hull": "test_multistep_rel_err_inside_hull",  # inputs inside the training's
    "val_err": "val_final_multistep_rel_err",  # against the noisy validation data
    "regret": "regret",
    "rho_at_u_star": "spectral_radius_at_u_star",
    "fit_s": "time_fit_s",
}


def one_job(name: str, noise: float, seed: int, parent: Parent, args) -> dict:
    """One model at one noise level and seed, as a nested child run."""
    overrides = [
        *MODELS[name],
        f"dataset.noise={noise}",
        "dataset.noise_kind=relative",
        f"seed={seed}",
        "torch_threads=1",
        "program.target=x3",
        "tracking.log_model=false",
        "trainer.enable_progress_bar=false",
        *args.overrides,
    ]
    t0 = time.perf_counter()
    status, child = parent.run_job(overrides, f"{name}-noise{noise:g}-s{seed}")
    return {
        "model": name,
        "noise": noise,
        "seed": seed,
        "status": status,
        **from_metrics(child.data.metrics),
        "box_rho_max": box_rho_max(parent.uri, child),
        "job_s": time.perf_counter() - t0,
        "load_avg_1min": os.getloadavg()[0],
        "run_id": child.info.run_id,
    }


def from_metrics(m: dict[str, float]) -> dict:
    """A row's numbers from its job's metrics."""
    return {
        **{col: m.get(metric) for col, metric in METRICS.items()},
        "u_star": [round(m[f"u_star_{j}"], 3) for j in range(2) if f"u_star_{j}" in m],
    }


def box_rho_max(uri: str, run: mlflow.entities.Run, n: int = 11) -> float | None:
    """The largest spectral radius of the logged model's A(u) (Kx for additive models) over an
    n x n grid of the input box (> 1: rollouts at some inputs grow; None: no model logged)."""
    if "model/koopman.pt" not in {
        a.path for a in mlflow.MlflowClient(uri).list_artifacts(run.info.run_id, "model")
    }:
        return None
    box = [ast.literal_eval(run.data.params[f"system.input_{s}"]) for s in ("low", "high")]
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(*box, strict=True)]
    grid = np.stack(np.meshgrid(*axes), -1).reshape(-1, len(axes))
    rho = SteadyStateMap(job_model(uri, run.info.run_id)).spectral_radius(torch.as_tensor(grid))
    return float(rho.max())


def refresh(table: pd.DataFrame, uri: str) -> pd.DataFrame:
    """Every row's numbers read again from its run in the store at ``uri`` (new columns)."""
    client = mlflow.MlflowClient(uri)
    rows = []
    for row in table.to_dict("records"):
        run = client.get_run(row["run_id"])
        rows.append({**row, **from_metrics(run.data.metrics), "box_rho_max": box_rho_max(uri, run)})
    return pd.DataFrame(rows)


def merge(path: Path, rows: list[dict]) -> pd.DataFrame:
    """The CSV at ``path`` with ``rows`` added (a row replaces one of the same model, noise
    and seed), sorted."""
    new = pd.DataFrame(rows)
    if path.exists():
        old = pd.read_csv(path)
        if len(new):
            done = set(map(tuple, new[KEY].astype({"noise": float}).values.tolist()))
            old = old[[tuple(r) not in done for r in old[KEY].values.tolist()]]
        new = pd.concat([old, new], ignore_index=True)
    return new.sort_values(KEY, key=_model_order).reset_index(drop=True)


def _model_order(col: pd.Series) -> pd.Series:
    return col.map(list(MODELS).index) if col.name == "model" else col


def figure(table: pd.DataFrame, path: Path) -> Path:
    """Test error and regret vs noise per model: the first seed as a line, the others as
    dots (not every level has every seed)."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    specs = [
        ("test_err", "mean 99-step test error\n(noise-free test trajectories)"),
        ("test_err_median", "median 99-step test error\n(noise-free test trajectories)"),
        ("regret", "x3 regret on the true ODE\n(0 drawn at 1e-5 %)"),
    ]
    ok = table[table.status == "ok"]
    for ax, (col, title) in zip(axes, specs, strict=True):
        first = ok.seed.min()
        for name, part in ok.groupby("model", sort=False):
            y = part[col].clip(lower=1e-7) * 100
            line = part.seed == first
            (drawn,) = ax.plot(part.noise[line] * 100, y[line], marker="o", label=name)
            ax.scatter(part.noise[~line] * 100, y[~line], s=25, marker="x", color=drawn.get_color())
        ax.set_yscale("log")
        ax.set_xlabel("measurement noise [% of each state's std]")
        ax.set_ylabel(f"{col.replace('_', ' ')} [%]")
        ax.set_title(title, fontsize=10)
    axes[-1].legend(fontsize=8, title=f"line: seed {first}; x: other seeds", title_fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def summary(table: pd.DataFrame) -> pd.DataFrame:
    """One row per model and noise level: each seed's number, seeds in order, " / " apart
    (errors and regret in %)."""

    def per_seed(col: str, pct: bool) -> pd.Series:
        fmt = (lambda x: f"{100 * x:.3g}") if pct else (lambda x: f"{x:.3g}")
        return table.groupby(["model", "noise"], sort=False)[col].agg(
            lambda xs: " / ".join("-" if pd.isna(x) else fmt(x) for x in xs)
        )

    out = pd.DataFrame(
        {
            "seeds": table.groupby(["model", "noise"], sort=False)["seed"].agg(
                lambda xs: ",".join(map(str, xs))
            ),
            "test err % (mean)": per_seed("test_err", True),
            "test err % (median)": per_seed("test_err_median", True),
            "x3 regret %": per_seed("regret", True),
            "box rho max": per_seed("box_rho_max", False),
        }
    ).reset_index()
    out["noise"] = (100 * out["noise"]).map(lambda x: f"{x:g}%")
    return out


def write_outputs(table: pd.DataFrame, out: Path) -> list[Path]:
    """``noise.csv``, ``noise.md`` (every row, then one per model and level) and
    ``noise.png``."""
    table.to_csv(out / "noise.csv", index=False)
    rows = table[[c for c in COLUMNS if c in table]].to_markdown(index=False, floatfmt=".4g")
    per_level = summary(table).to_markdown(index=False)
    (out / "noise.md").write_text(per_level + "\n\n" + rows + "\n")
    return [out / "noise.csv", out / "noise.md", figure(table, out / "noise.png")]


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--out", type=Path, default=Path("noise_out"))
    ap.add_argument("--tracking-uri", default=None)
    ap.add_argument("--experiment", default="noise")
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
    ap.add_argument("--levels", nargs="+", type=float, default=list(LEVELS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--report-only", action="store_true", help="redraw from noise.csv")
    ap.add_argument("overrides", nargs="*", help="Hydra overrides for every job")
    args = ap.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.report_only:
        table = merge(args.out / "noise.csv", [])
        if args.tracking_uri:
            table = refresh(table, args.tracking_uri)
        write_outputs(table, args.out)
        return
    params = {
        "models": ",".join(args.models),
        "levels": ",".join(map(str, args.levels)),
        "seeds": ",".join(map(str, args.seeds)),
        "overrides": " ".join(args.overrides),
    }
    with parent_run(args.tracking_uri, args.experiment, "noise", params) as parent:
        csv = args.out / "noise.csv"
        for name in args.models:
            for seed in args.seeds:
                for noise in args.levels:
                    row = one_job(name, noise, seed, parent, args)
                    merge(csv, [row]).to_csv(csv, index=False)  # kept if a later job dies
                    print({k: row[k] for k in COLUMNS}, flush=True)
        for path in write_outputs(merge(csv, []), args.out):
            parent.client.log_artifact(parent.run_id, str(path))
        print((args.out / "noise.md").read_text())


if __name__ == "__main__":
    main()
