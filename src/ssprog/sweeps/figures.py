"""Sweep figures: each main metric against one swept parameter."""

from __future__ import annotations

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
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics), 3.0), squeeze=False)
    x = table[key]
    numeric = pd.api.types.is_numeric_dtype(x)
    cats = list(dict.fromkeys(x.astype(str))) if not numeric else []
    pos = x.astype(float) if numeric else x.astype(str).map({c: i for i, c in enumerate(cats)})
    for ax, metric in zip(axes[0], metrics, strict=True):
        y = table[metric].astype(float)
        ok = np.isfinite(y) & np.isfinite(pos.astype(float))
        ax.plot(pos[ok], y[ok], "o", alpha=0.6, ms=5)
        if ok.any():
            mean = y[ok].groupby(pos[ok]).mean().sort_index()
            ax.plot(
                mean.index,
                mean.values,
                "-" if numeric else "_",
                color="C3",
                lw=1.5,
                ms=20,
                label="mean",
            )
            ax.legend(fontsize=7)
        if not numeric:
            ax.set_xticks(range(len(cats)), cats, rotation=30 if len(cats) > 4 else 0)
        elif (pos[ok] > 0).all() and pos[ok].max() / max(pos[ok].min(), 1e-300) > 30:
            ax.set_xscale("log")
        ax.set_xlabel(key)
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"{', '.join(metrics)} vs {key} ({int(table[metrics[0]].notna().sum())} runs)", fontsize=9
    )
    fig.tight_layout()
    return fig
