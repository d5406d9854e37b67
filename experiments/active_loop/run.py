"""Design-test-learn loop vs random / Sobol experiments on the default IFFL (max x3).

    python experiments/active_loop/run.py --seeds 0 1 2 --store /work/scratch/loop

runs, for every seed and strategy, the loop that the command printed for it runs
(``ssprog-loop <overrides>``), in one process (the true optimum is computed once), then writes
``results.csv`` (one row per seed, strategy and round), ``table.md`` (mean and range over the
seeds) and ``regret_vs_experiments.png`` here."""

from __future__ import annotations

import argparse
import logging
import warnings
from dataclasses import asdict
from pathlib import Path

import pandas as pd

from ssprog.comparison import compose_job
from ssprog.loop.run import run_loop

HERE = Path(__file__).parent
STRATEGIES = ("program", "random", "sobol")
COMMON = [
    "model.ensemble=3",
    # the measured loops trained their members one after another (before batched training
    # became the default on 16 December 2026); batched members draw other numbers
    "model.ensemble_training=sequential",
    "program.robust=lcb",
    "loop.initial_trajectories=10",
    "loop.max_rounds=5",
    "loop.explore=1",
    "loop.tol=1e-6",  # run every round, for the comparison (the widths are reported)
    "torch_threads=1",
    "trainer.enable_progress_bar=false",
    "tracking.log_model=false",
]


def overrides(seed: int, strategy: str, store: Path, extra: list[str]) -> list[str]:
    """The loop's command-line overrides (``ssprog-loop`` adds ``loop=default``)."""
    uri = f"sqlite:///{store / 'mlflow.db'}"
    return [
        *COMMON,
        *extra,
        f"loop.strategy={strategy}",
        f"seed={seed}",
        f"tracking.tracking_uri={uri}",
    ]


def run(
    seeds: list[int],
    store: Path,
    strategies: tuple[str, ...],
    out: Path = HERE / "results.csv",
    extra: list[str] | None = None,
    label: str | None = None,
) -> pd.DataFrame:
    """Every loop, one after another; the rows so far are written after each (``label``
    names the strategy column where ``extra`` overrides make a variant of a strategy)."""
    rows = []
    for seed in seeds:
        for strategy in strategies:
            ov = overrides(seed, strategy, store, list(extra or []))
            print("ssprog-loop " + " ".join(ov), flush=True)
            res = run_loop(compose_job(["loop=default", *ov]))
            name = label or strategy
            rows += [{"seed": seed, "strategy": name, **asdict(r)} for r in res.rows]
            pd.DataFrame(rows).to_csv(out, index=False)
    return pd.DataFrame(rows)


def table(df: pd.DataFrame) -> str:
    """Mean [min, max] over the seeds of the regret and the steady-state error (and the mean
    objective error at u*, where the rows have it), per round."""
    g = df.groupby(["round", "strategy"])
    obj = "obj_err" in df  # rows written since the loop's rows carry the objective error
    out = [
        "| round | experiments | strategy | seeds | regret mean [min, max] | "
        + ("objective error at u* mean | " if obj else "")
        + "ss err at u* mean [min, max] | interval width mean |",
        "|---|---|---|---|---|---|---|" + ("---|" if obj else ""),
    ]
    for (r, s), d in g:
        out.append(
            f"| {r} | {int(d.n_experiments.iloc[0])} | {s} | {len(d)} | "
            f"{d.regret.mean():.3%} [{d.regret.min():.3%}, {d.regret.max():.3%}] | "
            + (f"{d.obj_err.mean():.2%} | " if obj else "")
            + f"{d.ss_err.mean():.2%} [{d.ss_err.min():.2%}, {d.ss_err.max():.2%}] | "
            f"{d.width.mean():.2%} |"
        )
    return "\n".join(out) + "\n"


def figure(
    df: pd.DataFrame, path: Path, objective: str = "x3 regret of u* on the true IFFL"
) -> None:
    """Regret, the model's error in the objective at u* (where the rows carry it) and its
    steady-state error over all states vs experiments: seed mean, band over the seeds."""
    from textwrap import fill

    from ssprog.plotting import plt

    panels = [("regret", f"{objective} (0 drawn at 1e-5)")]
    if "obj_err" in df:
        panels.append(("obj_err", "model's relative error in the objective at u*"))
    panels.append(("ss_err", "model's steady-state relative error at u* (all states)"))
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.8), layout="constrained")
    for ax, (col, title) in zip(axes, panels, strict=True):
        for s, d in df.groupby("strategy"):
            g = d.groupby("n_experiments")[col]
            n = g.mean().index
            ax.plot(n, g.mean().clip(lower=1e-5), "o-", label=s)
            ax.fill_between(n, g.min().clip(lower=1e-5), g.max().clip(lower=1e-5), alpha=0.2)
        ax.set_yscale("log")
        ax.set_xlabel("experiments added")
        ax.set_ylabel("seed mean (band: min-max over the seeds)")
        ax.set_title(fill(title, 48), fontsize=10)
    axes[0].legend()
    fig.savefig(path, dpi=110)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", help="default: 0 (with --report-only: all)")
    p.add_argument("--store", type=Path, default=Path("/work/scratch/loop"))
    p.add_argument(
        "--strategies", nargs="+", help=f"default: {list(STRATEGIES)} (--report-only: all)"
    )
    p.add_argument("--report-only", action="store_true", help="table + figure of --results")
    p.add_argument(
        "--title",
        default="x3 regret of u* on the true IFFL",
        help="the regret panel's title (e.g. 'x6 regret of u* on the true promoter')",
    )
    p.add_argument(
        "--set", nargs="*", default=[], help="more overrides, e.g. loop.explore_radius=0.1"
    )
    p.add_argument("--label", help="the strategy column's name for a --set variant")
    p.add_argument(
        "--suffix",
        default="",
        help="table<suffix>.md and regret_vs_experiments<suffix>.png (e.g. _sep_ux)",
    )
    p.add_argument(
        "--results",
        type=Path,
        nargs="+",
        default=[HERE / "results.csv"],
        help="where the rows go (with --report-only: the files to read, merged)",
    )
    a = p.parse_args()
    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    warnings.filterwarnings("ignore")
    a.store.mkdir(parents=True, exist_ok=True)
    if a.report_only:
        df = pd.concat([pd.read_csv(f) for f in a.results], ignore_index=True)
        df = df[df.seed.isin(a.seeds)] if a.seeds else df
        df = df[df.strategy.isin(a.strategies)] if a.strategies else df
    else:
        strategies = tuple(a.strategies or STRATEGIES)
        df = run(a.seeds or [0], a.store, strategies, a.results[0], a.set, a.label)
    (HERE / f"table{a.suffix}.md").write_text(table(df))
    figure(df, HERE / f"regret_vs_experiments{a.suffix}.png", a.title)
    print(table(df))


if __name__ == "__main__":
    main()
