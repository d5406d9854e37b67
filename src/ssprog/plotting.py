"""Figures of a run: prediction vs truth, target under u*, steady-state landscapes, spectrum."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402


def prediction_figure(
    t: np.ndarray, true: np.ndarray, pred: np.ndarray, state_names: Sequence[str], title: str = ""
) -> Figure:
    """Paper Fig. 1: multi-step prediction (dashed) against the true trajectory (dotted)."""
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    for i, name in enumerate(state_names):
        (line,) = ax.plot(t, true[:, i], ":", lw=2.2, label=f"{name} true")
        ax.plot(t, pred[:, i], "--", color=line.get_color(), lw=1.5, label=f"{name} predicted")
    ax.set(xlabel="time", ylabel="state", title=title or "multi-step prediction vs truth")
    ax.legend(ncol=2, fontsize=7, frameon=False)
    return fig


def target_response_figure(
    t: np.ndarray, star: np.ndarray, others: np.ndarray, target_name: str, u_star: np.ndarray
) -> Figure:
    """Paper Fig. 2: the target over time under u* (black dashed) and under random inputs."""
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    for k, y in enumerate(others):
        ax.plot(t, y, color="0.6", lw=1, label="random inputs" if k == 0 else None)
    ax.plot(t, star, "k--", lw=2.2, label=f"u* = {np.round(u_star, 3).tolist()}")
    ax.set(xlabel="time", ylabel=target_name, title=f"true {target_name} under u* and random u")
    ax.legend(frameon=False)
    return fig


def landscape_figure(
    grid_u: np.ndarray,
    true_j: np.ndarray,
    pred_j: np.ndarray,
    u_star: np.ndarray,
    u_opt: np.ndarray,
    input_names: Sequence[str],
    label: str,
    u_train: np.ndarray | None = None,
) -> Figure:
    """True and model-predicted steady-state objective over the first two inputs (with the
    training inputs ``u_train``, if given: where the model's landscape is extrapolated)."""
    n = int(round(np.sqrt(len(grid_u))))
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), constrained_layout=True, sharey=True)
    finite = np.concatenate([true_j[np.isfinite(true_j)], pred_j[np.isfinite(pred_j)]])
    levels = np.linspace(finite.min(), finite.max(), 30) if finite.size else 30
    for ax, values, name in zip(axes, (true_j, pred_j), ("true ODE", "Koopman model"), strict=True):
        cs = ax.contourf(
            grid_u[:, 0].reshape(n, n),
            grid_u[:, 1].reshape(n, n),
            values.reshape(n, n),
            levels=levels,
            cmap="viridis",
        )
        if u_train is not None:
            ax.plot(
                u_train[:, 0],
                u_train[:, 1],
                "x",
                color="0.85",
                ms=4,
                mew=0.8,
                label="training inputs",
            )
        ax.plot(*u_opt[:2], "w*", ms=16, mec="k", label="true optimum")
        ax.plot(*u_star[:2], "rX", ms=11, mec="k", label="u* (model)")
        ax.set(xlabel=input_names[0], title=f"{label}: {name}")
    axes[0].set_ylabel(input_names[1])
    axes[0].legend(loc="best", fontsize=8)
    fig.colorbar(cs, ax=axes, label=label)
    return fig


def eigenvalue_figure(eig: np.ndarray) -> Figure:
    """Eigenvalues of Kx with the unit circle."""
    fig, ax = plt.subplots(figsize=(4.6, 4.6), constrained_layout=True)
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(th), np.sin(th), "k-", lw=0.8)
    ax.scatter(eig.real, eig.imag, s=22, c="C3", zorder=3)
    ax.axhline(0, color="0.8", lw=0.5)
    ax.axvline(0, color="0.8", lw=0.5)
    ax.set(
        xlabel="Re",
        ylabel="Im",
        aspect="equal",
        title=f"eigenvalues of Kx (rho = {np.abs(eig).max():.4f})",
    )
    return fig


def training_curves_figure(history: dict[str, list[tuple[int, float]]]) -> Figure:
    """Logged training / validation metrics against step."""
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    for name, pts in sorted(history.items()):
        if pts:
            steps, vals = zip(*pts, strict=True)
            ax.semilogy(steps, vals, label=name)
    ax.set(xlabel="step", title="training curves")
    ax.legend(fontsize=7, frameon=False)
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
    fig, ax = plt.subplots(figsize=(6.2, 4.8), constrained_layout=True)
    pct = 100 * errors
    if u_test.shape[1] == 1:
        _error_by_one_input(ax, u_test, pct, outside, u_train, u_val, input_names)
    else:
        _error_by_two_inputs(fig, ax, u_test, pct, outside, u_train, u_val, input_names)
    inside = errors[~outside].mean() if np.any(~outside) else np.nan
    beyond = errors[outside].mean() if np.any(outside) else np.nan
    ax.set_title(
        f"test error by input: mean {errors.mean():.2%}; inside hull {inside:.2%}, "
        f"outside {beyond:.2%} ({int(outside.sum())}/{len(errors)})",
        fontsize=9,
    )
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=4, frameon=False)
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
    ax.set(xlabel=input_names[0], ylabel="99-step relative error (%)")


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
    fig.colorbar(sc, ax=ax, label="test 99-step relative error (%)")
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
) -> Figure:
    """An ensemble's predicted steady-state objective over the first two inputs: the members'
    mean and their spread (std), with every member's own u*, the robust u* and the true
    optimum."""
    n = int(round(np.sqrt(len(grid_u))))
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.2), constrained_layout=True, sharey=True)
    shape = (n, n)
    for ax, values, title, cmap in (
        (axes[0], mean_j, f"predicted {label}: members' mean", "viridis"),
        (axes[1], std_j, f"predicted {label}: members' std", "magma"),
    ):
        cs = ax.contourf(
            grid_u[:, 0].reshape(shape),
            grid_u[:, 1].reshape(shape),
            values.reshape(shape),
            levels=30,
            cmap=cmap,
        )
        fig.colorbar(cs, ax=ax)
        ax.plot(
            member_u[:, 0], member_u[:, 1], "o", color="w", mec="k", ms=6, label="members' own u*"
        )
        ax.plot(*u_opt[:2], "w*", ms=16, mec="k", label="true optimum")
        ax.plot(*u_star[:2], "rX", ms=11, mec="k", label="robust u*")
        ax.set(xlabel=input_names[0], title=title)
    axes[0].set_ylabel(input_names[1])
    axes[0].legend(loc="best", fontsize=8, framealpha=0.7)
    return fig
