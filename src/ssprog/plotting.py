"""Figures of a run: prediction vs truth, target under u*, steady-state landscapes, spectrum.

Every axis is labelled (callers pass names with units), legends sit outside the data, titles
are wrapped to the figure's width, and the u* / true-optimum markers are drawn above
everything (unclipped, on a padded input box) so that they stay visible on the box edge.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patheffects  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.colors import Normalize, PowerNorm  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

#: Readable y labels of the logged training curves (others keep their metric name).
CURVE_LABELS = {
    "train_loss": "training loss",
    "val_multistep_rel_err": "validation multi-step\nrelative error",
}
_MARKER_Z = 10  # markers above contours, hatching and training inputs
_OUTLINE = [patheffects.withStroke(linewidth=3.0, foreground="k")]


def wrap(text: str, width_in: float, fontsize: float = 10.0) -> str:
    """``text`` broken into lines that fit ``width_in`` inches at ``fontsize`` points."""
    chars = max(int(width_in * 72 / (0.56 * fontsize)), 10)
    return "\n".join(textwrap.fill(line, chars) for line in text.splitlines() or [""])


def _set_title(ax: Axes, text: str, fontsize: float = 10.0) -> None:
    """An axes title wrapped to the axes' share of the figure's width."""
    fig = ax.get_figure()
    width = fig.get_figwidth() * ax.get_position().width
    ax.set_title(wrap(text, width, fontsize), fontsize=fontsize)


def _suptitle(fig: Figure, text: str, fontsize: float = 10.0) -> None:
    fig.suptitle(wrap(text, 0.95 * fig.get_figwidth(), fontsize), fontsize=fontsize)


def _pad_box(ax: Axes, grid_u: np.ndarray, frac: float = 0.04) -> None:
    """Axis limits a little beyond the input box, so markers on its edge are whole."""
    for k, set_lim in enumerate((ax.set_xlim, ax.set_ylim)):
        lo, hi = float(np.min(grid_u[:, k])), float(np.max(grid_u[:, k]))
        pad = frac * (hi - lo) if hi > lo else 0.5
        set_lim(lo - pad, hi + pad)


def _landscape_panel(
    ax: Axes,
    u_star: np.ndarray | None,
    u_opt: np.ndarray | None,
    star_label: str,
    grid_u: np.ndarray,
    input_names: Sequence[str],
    title: str,
) -> None:
    """The markers, padded box, input labels and title of one landscape panel."""
    _optimum_markers(ax, u_star, u_opt, star_label)
    _pad_box(ax, grid_u)
    ax.set(xlabel=input_names[0], ylabel=input_names[1])
    ax.tick_params(labelleft=True)
    _set_title(ax, title, 9.5)


def _optimum_markers(ax: Axes, u_star: np.ndarray, u_opt: np.ndarray, star_label: str) -> None:
    """The true optimum as a large white ring, u* as a red cross inside it: both visible
    where they coincide and where they sit on the box edge."""
    ax.plot(
        *u_opt[:2],
        "o",
        ms=17,
        mfc="none",
        mec="w",
        mew=2.0,
        path_effects=_OUTLINE,
        clip_on=False,
        zorder=_MARKER_Z,
        label="true optimum",
    )
    ax.plot(
        *u_star[:2],
        "X",
        ms=10,
        color="r",
        mec="k",
        mew=0.9,
        clip_on=False,
        zorder=_MARKER_Z + 1,
        label=star_label,
    )


def _shared_legend(fig: Figure, ax: Axes, ncol: int = 4, extra: Sequence[Patch] = ()) -> None:
    """One legend for the figure, below its panels (outside the data)."""
    handles, labels = ax.get_legend_handles_labels()
    handles, labels = [*handles, *extra], [*labels, *(h.get_label() for h in extra)]
    if handles:
        fig.legend(
            handles, labels, loc="outside lower center", ncol=ncol, fontsize=8, frameon=False
        )


def prediction_figure(
    t: np.ndarray,
    true: np.ndarray,
    pred: np.ndarray,
    state_names: Sequence[str],
    title: str = "",
    *,
    time_label: str = "time (a.u.)",
    value_label: str = "state (a.u.)",
) -> Figure:
    """Paper Fig. 1: multi-step prediction (dashed) against the true trajectory (dotted);
    the legend, one entry per state and one per line style, beside the axes. States of very
    different sizes (largest peak > 30 x the median one) share a symmetric-log axis."""
    fig, ax = plt.subplots(figsize=(8, 4.4), layout="constrained")
    n = len(state_names)
    colours = [plt.get_cmap("tab20" if n > 10 else "tab10")(i % 20) for i in range(n)]
    handles = []
    for i, name in enumerate(state_names):
        ax.plot(t, true[:, i], ":", color=colours[i], lw=2.2)
        ax.plot(t, pred[:, i], "--", color=colours[i], lw=1.5)
        handles.append(Line2D([], [], color=colours[i], lw=2.5, label=name))
    handles += [
        Line2D([], [], color="0.3", ls=":", lw=2.2, label="true"),
        Line2D([], [], color="0.3", ls="--", lw=1.5, label="predicted"),
    ]
    peaks = np.nanmax(np.abs(true), axis=0) if true.size else np.ones(1)
    small = float(np.median(peaks))
    if small > 0 and peaks.max() > 30 * small:
        ax.set_yscale("symlog", linthresh=small / 10)
        value_label += ", symmetric-log scale"
    ax.set(xlabel=time_label, ylabel=value_label)
    _set_title(ax, title or "multi-step prediction vs truth", 9.5)
    fig.legend(handles=handles, loc="outside right upper", fontsize=8, frameon=False)
    return fig


def target_response_figure(
    t: np.ndarray,
    star: np.ndarray,
    others: np.ndarray,
    target_name: str,
    u_star: np.ndarray,
    *,
    time_label: str = "time (a.u.)",
    value_label: str | None = None,
    title: str | None = None,
) -> Figure:
    """Paper Fig. 2: the target over time under u* (black dashed) and under random inputs
    (``value_label``: the y label, default ``target_name``)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.4), layout="constrained")
    for k, y in enumerate(others):
        ax.plot(t, y, color="0.6", lw=1, label="random inputs" if k == 0 else None)
    ax.plot(t, star, "k--", lw=2.2, label=f"u* = {np.round(u_star, 3).tolist()}")
    ax.set(xlabel=time_label, ylabel=value_label or target_name)
    _set_title(ax, title or f"true {target_name} under u* and random u")
    fig.legend(loc="outside lower center", ncol=2, fontsize=8, frameon=False)
    return fig


def _clip_extend(values: np.ndarray, lo: float, hi: float) -> str:
    """The colour bar's ``extend`` for ``values`` on the scale [lo, hi]."""
    v = values[np.isfinite(values)]
    below, above = bool(np.any(v < lo)), bool(np.any(v > hi))
    return {(False, False): "neither", (True, False): "min", (False, True): "max"}.get(
        (below, above), "both"
    )


def landscape_figure(
    grid_u: np.ndarray,
    true_j: np.ndarray,
    pred_j: np.ndarray,
    u_star: np.ndarray,
    u_opt: np.ndarray,
    input_names: Sequence[str],
    label: str,
    u_train: np.ndarray | None = None,
    *,
    title: str | None = None,
    sqrt_scale: bool = False,
) -> Figure:
    """True and model-predicted steady-state objective over the first two inputs, side by
    side on one colour scale: the TRUE landscape's. The model's values beyond it are clipped
    (hatched, colour-bar arrows). ``u_train``: the training inputs (where the model's
    landscape is extrapolated); ``label``: the colour bar's label; ``sqrt_scale``: colours
    by the square root of the offset from the true minimum (squared distances: resolves the
    basin around the target)."""
    n = int(round(np.sqrt(len(grid_u))))
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.9), layout="constrained", sharey=True)
    true_ok = true_j[np.isfinite(true_j)]
    scale = true_ok if true_ok.size else pred_j[np.isfinite(pred_j)]
    lo, hi = (float(scale.min()), float(scale.max())) if scale.size else (0.0, 1.0)
    if not hi > lo:
        lo, hi = lo - 0.5, hi + 0.5
    ramp = np.linspace(0.0, 1.0, 30)
    levels = lo + (hi - lo) * (ramp**2 if sqrt_scale else ramp)
    norm = PowerNorm(0.5, lo, hi) if sqrt_scale else Normalize(lo, hi)
    extend = _clip_extend(pred_j, lo, hi)
    clipped = extend != "neither"
    uu = grid_u[:, 0].reshape(n, n), grid_u[:, 1].reshape(n, n)
    names = ("true ODE", "Koopman model" + (" (clipped to the true range)" if clipped else ""))
    for ax, values, name in zip(axes, (true_j, pred_j), names, strict=True):
        cs = ax.contourf(
            *uu, values.reshape(n, n), levels=levels, cmap="viridis", norm=norm, extend=extend
        )
        if u_train is not None:
            ax.plot(
                u_train[:, 0],
                u_train[:, 1],
                "x",
                color="0.85",
                ms=4,
                mew=0.8,
                zorder=_MARKER_Z - 1,
                label="training inputs",
            )
        _landscape_panel(ax, u_star, u_opt, "u* (model)", grid_u, input_names, name)
    if clipped:  # hatch the model's values beyond the true range
        z = pred_j.reshape(n, n)
        finite = z[np.isfinite(z)]
        bounds = [min(finite.min(), lo) - 1, lo, hi, max(finite.max(), hi) + 1]
        axes[1].contourf(*uu, z, levels=bounds, colors="none", hatches=["\\\\", None, "//"])
    note = "; square-root colour scale" if sqrt_scale else ""
    note += "; the model's values clipped" if clipped else ""
    cbar_label = wrap(label + note, 4.2)
    ticks = lo + (hi - lo) * np.linspace(0, 1, 6) ** 2 if sqrt_scale else MaxNLocator(7)
    cbar = fig.colorbar(cs, ax=list(axes), label=cbar_label, ticks=ticks, format="%.3g")
    cbar.ax.tick_params(labelsize=8)
    _suptitle(fig, title or label)
    hatched = Patch(
        facecolor="none", edgecolor="k", hatch="//", label="model beyond the true range"
    )
    _shared_legend(fig, axes[1], extra=[hatched] if clipped else [])
    return fig


def eigenvalue_figure(eig: np.ndarray) -> Figure:
    """Eigenvalues of Kx with the unit circle."""
    fig, ax = plt.subplots(figsize=(4.8, 4.8), layout="constrained")
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(th), np.sin(th), "k-", lw=0.8)
    ax.scatter(eig.real, eig.imag, s=22, c="C3", zorder=3)
    ax.axhline(0, color="0.8", lw=0.5)
    ax.axvline(0, color="0.8", lw=0.5)
    ax.set(xlabel="Re(λ)", ylabel="Im(λ)", aspect="equal")
    _set_title(ax, f"eigenvalues λ of Kx (spectral radius {np.abs(eig).max():.4f})")
    return fig


def training_curves_figure(history: dict[str, list[tuple[int, float]]]) -> Figure:
    """Logged training / validation metrics against the optimiser step, one panel each (log
    scale where a curve spans a decade or more, linear otherwise: labelled ticks either way)."""
    names = [name for name, pts in sorted(history.items()) if pts] or ["(no metrics logged)"]
    fig, axes = plt.subplots(
        len(names), 1, figsize=(6.4, 1.3 + 1.9 * len(names)), layout="constrained", sharex=True
    )
    axes = np.atleast_1d(axes)
    for ax, name in zip(axes, names, strict=True):
        if history.get(name):
            steps, vals = zip(*history[name], strict=True)
            ax.plot(steps, vals, color="C0")
            v = np.asarray(vals, float)
            v = v[np.isfinite(v)]
            if v.size and v.min() > 0 and v.max() >= 10 * v.min():
                ax.set_yscale("log")
        ax.set_ylabel(CURVE_LABELS.get(name, name), fontsize=9)
        ax.grid(alpha=0.3, which="both")
    for ax in axes:  # every panel labelled, the inner ones too
        ax.set_xlabel("optimiser step")
        ax.tick_params(labelbottom=True)
    _set_title(axes[0], "training curves")
    return fig


def error_by_input_figure(
    u_test: np.ndarray,
    errors: np.ndarray,
    outside: np.ndarray,
    u_train: np.ndarray,
    u_val: np.ndarray,
    input_names: Sequence[str],
) -> Figure:
    """Each test trajectory's multi-step error at its (mean) input, over the first two inputs
    (against the input for one), with the training and validation inputs: where the model is
    asked to extrapolate. Test trajectories outside the training inputs' hull are ringed."""
    fig, ax = plt.subplots(figsize=(6.4, 5.2), layout="constrained")
    pct = 100 * errors
    if u_test.shape[1] == 1:
        _error_by_one_input(ax, u_test, pct, outside, u_train, u_val, input_names)
    else:
        _error_by_two_inputs(fig, ax, u_test, pct, outside, u_train, u_val, input_names)
    inside = errors[~outside].mean() if np.any(~outside) else np.nan
    beyond = errors[outside].mean() if np.any(outside) else np.nan
    _set_title(
        ax,
        f"test error by input: mean {errors.mean():.2%}; inside the training hull "
        f"{inside:.2%}, outside {beyond:.2%} ({int(outside.sum())}/{len(errors)} outside)",
        9,
    )
    fig.legend(loc="outside lower center", ncol=4, fontsize=7, frameon=False)
    return fig


def _error_by_one_input(
    ax: Axes,
    u_test: np.ndarray,
    pct: np.ndarray,
    outside: np.ndarray,
    u_train: np.ndarray,
    u_val: np.ndarray,
    input_names: Sequence[str],
) -> None:
    """`error_by_input_figure`'s panel for one input: error (%) against the input."""
    ax.scatter(u_test[:, 0], pct, c="C3", s=24, label="test trajectory")
    ax.scatter(
        u_test[outside, 0],
        pct[outside],
        s=90,
        facecolors="none",
        edgecolors="k",
        label="input outside training hull",
    )
    for k, (u, label) in enumerate(((u_train, "training inputs"), (u_val, "validation"))):
        ax.plot(u[:, 0], np.zeros(len(u)), "|", color=("k", "0.55")[k], ms=14, label=label)
    ax.set(xlabel=input_names[0], ylabel="multi-step relative error (%)")


def _error_by_two_inputs(
    fig: Figure,
    ax: Axes,
    u_test: np.ndarray,
    pct: np.ndarray,
    outside: np.ndarray,
    u_train: np.ndarray,
    u_val: np.ndarray,
    input_names: Sequence[str],
) -> None:
    """`error_by_input_figure`'s panel for several inputs: error (%) as colour over u0, u1."""
    sc = ax.scatter(
        u_test[:, 0],
        u_test[:, 1],
        c=pct,
        cmap="magma_r",
        s=60,
        edgecolors="0.3",
        linewidths=0.5,
        vmin=0,
        label="test trajectory",
    )
    ax.scatter(
        u_test[outside, 0],
        u_test[outside, 1],
        s=170,
        facecolors="none",
        edgecolors="k",
        linewidths=1.2,
        label="outside training hull",
    )
    ax.plot(u_train[:, 0], u_train[:, 1], "kx", ms=6, label="training inputs")
    if len(u_val):
        ax.plot(u_val[:, 0], u_val[:, 1], "+", color="0.45", ms=8, label="validation")
    fig.colorbar(sc, ax=ax, label="test multi-step relative error (%)")
    ax.set(xlabel=input_names[0], ylabel=input_names[1])


def ensemble_landscape_figure(
    grid_u: np.ndarray,
    mean_j: np.ndarray,
    std_j: np.ndarray,
    member_u: np.ndarray,
    u_star: np.ndarray,
    u_opt: np.ndarray,
    input_names: Sequence[str],
    label: str,
    *,
    title: str | None = None,
) -> Figure:
    """An ensemble's predicted steady-state objective over the first two inputs: the members'
    mean and their spread (std), with every member's own u*, the robust u* and the true
    optimum (``label``: the objective's name and unit, for the colour bars)."""
    n = int(round(np.sqrt(len(grid_u))))
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.9), layout="constrained", sharey=True)
    shape = (n, n)
    for ax, values, what, cmap in (
        (axes[0], mean_j, "members' mean", "viridis"),
        (axes[1], std_j, "members' std", "magma"),
    ):
        cs = ax.contourf(
            grid_u[:, 0].reshape(shape),
            grid_u[:, 1].reshape(shape),
            values.reshape(shape),
            levels=30,
            cmap=cmap,
        )
        cbar = fig.colorbar(
            cs, ax=ax, label=wrap(f"{what} of predicted {label}", 3.6), ticks=MaxNLocator(7)
        )
        cbar.ax.tick_params(labelsize=8)
        ax.plot(
            member_u[:, 0],
            member_u[:, 1],
            "o",
            color="w",
            mec="k",
            ms=6,
            clip_on=False,
            zorder=_MARKER_Z - 1,
            label="members' own u*",
        )
        _landscape_panel(ax, u_star, u_opt, "robust u*", grid_u, input_names, f"predicted: {what}")
    _suptitle(fig, title or f"ensemble: predicted {label}")
    _shared_legend(fig, axes[0], ncol=3)
    return fig


def sweep_input_figure(
    swept: np.ndarray,
    true_at_u_star: np.ndarray,
    predicted: np.ndarray,
    true_best: np.ndarray,
    u_star: np.ndarray,
    u_best: np.ndarray,
    *,
    swept_label: str,
    value_label: str,
    input_labels: Sequence[str],
    title: str,
) -> Figure:
    """The programmed steady-state input-output function: left, the objective against the swept
    input (true at the model's u*, as the model predicts it, and the true best); right, the
    programmed inputs ``u_star`` (n, k) against it, with the true best's ``u_best`` (n, k)."""
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10.0, 4.4), layout="constrained")
    ax.plot(swept, true_best, "-", color="0.25", lw=2.2, label="true best at this value")
    ax.plot(swept, true_at_u_star, "o", color="C0", ms=5, label="true, at the model's u*")
    ax.plot(swept, predicted, "--", color="C1", lw=1.4, label="model's prediction at u*")
    ax.set(xlabel=swept_label, ylabel=value_label)
    _set_title(ax, "objective against the swept input")
    for k, name in enumerate(input_labels):
        bx.plot(swept, u_best[:, k], "-", color=f"C{k + 2}", lw=2.2, alpha=0.6)
        bx.plot(swept, u_star[:, k], "o", color=f"C{k + 2}", ms=5, label=f"{name}: u* (model)")
    bx.plot([], [], "-", color="0.5", lw=2.2, alpha=0.6, label="line: true best's input")
    bx.set(xlabel=swept_label, ylabel="programmed input")
    _set_title(bx, "the programmed inputs")
    for a in (ax, bx):
        a.legend(fontsize=8, frameon=False)
    _suptitle(fig, title)
    return fig
