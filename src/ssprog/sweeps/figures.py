"""Sweep figures: each main metric against one swept parameter."""

from __future__ import annotations

import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402


def metrics_vs_param_figure(table: pd.DataFrame, key: str, metrics: list[str]) -> Figure:
    """One panel per metric: every child as a dot, the mean over children with equal ``key``
    as a line (numeric parameters) or a bar outline (categorical ones). Failed children, with
    no metric, are left out."""
    width = 3.6 * len(metrics)
    fig, axes = plt.subplots(
        1, len(metrics), figsize=(width, 3.4), squeeze=False, layout="constrained"
    )
    x = table[key]
    numeric = pd.api.types.is_numeric_dtype(x)
    cats = list(dict.fromkeys(x.astype(str))) if not numeric else []
    pos = x.astype(float) if numeric else x.astype(str).map({c: i for i, c in enumerate(cats)})
    for ax, metric in zip(axes[0], metrics, strict=True):
        y = table[metric].astype(float)
        ok = np.isfinite(y) & np.isfinite(pos.astype(float))
        ax.plot(pos[ok], y[ok], "o", alpha=0.6, ms=5, label="one run")
        if ok.any():
            mean = y[ok].groupby(pos[ok]).mean().sort_index()
            ax.plot(
                mean.index,
                mean.values,
                "-" if numeric else "_",
                color="C3",
                lw=1.5,
                ms=20,
                label=f"mean over runs with equal {key}",
            )
        if not numeric:
            ax.set_xticks(range(len(cats)), cats, rotation=30 if len(cats) > 4 else 0)
            ax.set_xlim(-0.5, len(cats) - 0.5)  # the mean's bar outline whole at the ends
        elif (pos[ok] > 0).all() and pos[ok].max() / max(pos[ok].min(), 1e-300) > 30:
            ax.set_xscale("log")
        ax.set_xlabel(textwrap.fill(key, 40), fontsize=9)
        ax.set_ylabel(textwrap.fill(metric, 32), fontsize=9)
        ax.grid(alpha=0.3)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    if handles:  # one legend for all panels, below them
        fig.legend(handles, labels, loc="outside lower center", ncol=2, fontsize=7, frameon=False)
    title = f"{', '.join(metrics)} vs {key} ({int(table[metrics[0]].notna().sum())} runs)"
    fig.suptitle(textwrap.fill(title, max(int(width * 72 / (0.56 * 9)), 20)), fontsize=9)
    return fig
