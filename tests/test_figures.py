"""Every figure a run or a sweep draws is one a reviewer can read: each axis labelled (names
and units), colour bars labelled, no objective name ("max x3") where a state value is shown,
no text beyond the canvas, the target-point landscape on the true landscape's scale."""

from __future__ import annotations

import re
from types import SimpleNamespace

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure
from matplotlib.text import Text

from ssprog import figures, plotting
from ssprog.programming.objectives import Ratio, TargetPoint, TargetState
from ssprog.sweeps.figures import metrics_vs_param_figure
from ssprog.systems.combinatorial_promoter import CombinatorialPromoter
from ssprog.systems.iffl import IFFL

X0_PROMOTER = [1.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
OBJECTIVE_NAME = re.compile(r"\b(max|min) x\d")  # an objective's describe(), not a value


def _texts(fig: Figure) -> list[Text]:
    """The figure's visible, non-empty texts but tick labels (those beyond the view limits are
    never drawn; the drawn ones are checked through the figure's tight bounding box)."""
    ticks = {
        id(label)
        for ax in fig.axes
        for axis in (ax.xaxis, ax.yaxis)
        for tick in axis.get_major_ticks() + axis.get_minor_ticks()
        for label in (tick.label1, tick.label2)
    }
    return [
        t
        for t in fig.findobj(Text)
        if t.get_visible() and t.get_text().strip() and id(t) not in ticks
    ]


def check_figure(fig: Figure) -> None:
    """The checks every figure must pass (raises AssertionError naming the culprit)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        cbar = getattr(ax, "_colorbar", None)
        if cbar is not None:
            long_axis = ax.yaxis if cbar.orientation == "vertical" else ax.xaxis
            label = long_axis.label.get_text()
            assert label.strip(), "colour bar without a label"
            assert not OBJECTIVE_NAME.search(label), label
            continue
        for axis in (ax.xaxis, ax.yaxis):
            label = axis.label.get_text()
            assert label.strip(), f"axes {ax.get_title()!r}: {axis.axis_name} axis without label"
            assert not OBJECTIVE_NAME.search(label), label
    box = fig.bbox.padded(1.0)  # one pixel of rounding
    for text in _texts(fig):
        ext = text.get_window_extent(renderer)
        inside = box.x0 <= ext.x0 and ext.x1 <= box.x1 and box.y0 <= ext.y0 and ext.y1 <= box.y1
        assert inside, f"text {text.get_text()!r} leaves the canvas: {ext} not in {fig.bbox}"
    tight = fig.get_tightbbox(renderer)  # inches: legends, ticks and titles included
    full = fig.bbox_inches
    assert tight.x0 >= -0.02 and tight.y0 >= -0.02, tight
    assert tight.x1 <= full.x1 + 0.02 and tight.y1 <= full.y1 + 0.02, tight
    plt.close(fig)


RNG = np.random.default_rng(0)


def _grid(n: int = 9, hi: float = 10.0) -> np.ndarray:
    g = np.linspace(0.0, hi, n)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    return np.column_stack([uu.ravel(), vv.ravel()])


def _plotting_figures() -> dict[str, Figure]:
    """Every figure function of `ssprog.plotting`, with small synthetic inputs."""
    t = np.linspace(0, 20, 50)
    true = np.column_stack([np.sin(t + k) + k for k in range(11)])
    grid = _grid()
    true_j, pred_j = grid.sum(1), 60 * grid.sum(1)  # the model far beyond the true range
    u_star, u_opt = np.array([10.0, 10.0]), np.array([10.0, 10.0])  # coincide, on the edge
    u_test = RNG.uniform(0, 10, (12, 2))
    errors, outside = RNG.uniform(0, 0.2, 12), np.arange(12) % 3 == 0
    long_title = "a very long title " * 8
    return {
        "prediction": plotting.prediction_figure(
            t, true, true + 0.1, [f"x{i} DNA:A*:RNAP" for i in range(11)], long_title
        ),
        "prediction_wide_range": plotting.prediction_figure(  # symmetric-log axis
            t, true * np.r_[100.0, np.ones(10)], true, [f"x{i}" for i in range(11)]
        ),
        "target": plotting.target_response_figure(
            t, t, RNG.normal(size=(4, len(t))), "x3", u_star, value_label="x3(t) (a.u.)"
        ),
        "landscape": plotting.landscape_figure(
            grid,
            true_j,
            pred_j,
            u_star,
            u_opt,
            ["u0 (a.u.)", "u1 (a.u.)"],
            "x3 (a.u.)",
            u_train=u_test,
            title=long_title,
        ),  # fmt: skip
        "eigenvalues": plotting.eigenvalue_figure(np.exp(1j * np.linspace(0, 3, 8)) * 0.9),
        "training_curves": plotting.training_curves_figure(
            {"train_loss": [(1, 1.0), (2, 0.5)], "val_multistep_rel_err": [(1, 0.3), (2, 0.2)]}
        ),
        "training_curves_empty": plotting.training_curves_figure({"train_loss": []}),
        "error_by_two_inputs": plotting.error_by_input_figure(
            u_test, errors, outside, u_test, u_test[:3], ["u0 (a.u.)", "u1 (a.u.)"]
        ),
        "error_by_one_input": plotting.error_by_input_figure(
            u_test[:, :1], errors, outside, u_test[:, :1], u_test[:3, :1], ["u0 (a.u.)"]
        ),
        "ensemble_landscape": plotting.ensemble_landscape_figure(
            grid,
            true_j,
            0.1 * true_j,
            u_test[:3],
            u_star,
            u_opt,
            ["u0 (a.u.)", "u1 (a.u.)"],
            "steady-state x3 (a.u.)",
            title=long_title,
        ),  # fmt: skip
        "sweep_input": plotting.sweep_input_figure(
            np.linspace(0, 10, 20),
            np.linspace(1, 2.7, 20),
            np.linspace(1.1, 2.6, 20),
            np.linspace(1, 2.76, 20),
            np.linspace(0, 2.2, 20)[:, None],
            np.linspace(0, 2.4, 20)[:, None],
            swept_label="u1 (a.u.)",
            value_label="steady-state x3 (a.u.)",
            input_labels=["u0"],
            title=long_title,
        ),
    }


def _sweep_figures() -> dict[str, Figure]:
    numeric = pd.DataFrame(
        {
            "model.n_observables": [5, 5, 10, 10, 20],
            "test_multistep_rel_err": [0.1, 0.12, 0.05, np.nan, 0.04],
            "regret_true": [0.01, 0.02, 0.0, np.nan, 0.001],
            "u_star_distance_to_true_optimum": [1.0, 2.0, 0.5, np.nan, 0.1],
        }
    )
    cat = numeric.assign(model=["deepdmd", "deepdmd", "edmdc", "edmdc", "dmdc"])
    metrics = ["test_multistep_rel_err", "regret_true", "u_star_distance_to_true_optimum"]
    return {
        "sweep_numeric": metrics_vs_param_figure(numeric, "model.n_observables", metrics),
        "sweep_categorical": metrics_vs_param_figure(cat, "model", metrics[:2]),
    }


class _SSMap:
    """A steady-state map stand-in: x_e(u) linear in u; ``ensemble``: three scaled copies."""

    def __init__(self, n_states: int, members: int = 0) -> None:
        self.n, self.members = n_states, members
        self.ensemble = None if members else _SSMap(n_states, members=3)

    def numpy(self, u: np.ndarray) -> np.ndarray:
        x = np.repeat(u.sum(1, keepdims=True), self.n, 1) * np.arange(1, self.n + 1)
        if not self.members:
            return x
        return np.stack([x * (1 + 0.1 * k) for k in range(self.members)])


def _stage_results(system, robust: bool) -> tuple:
    """Duck-typed stage results for `figures.evaluation_figures` / `program_figures`."""
    n, m, steps = system.n_states, system.n_inputs, 12
    lo, hi = system.input_low, system.input_high
    traj = SimpleNamespace(X=RNG.uniform(0, 1, (4, steps, n)), U=RNG.uniform(lo, hi, (4, steps, m)))
    data = SimpleNamespace(test=traj, train=traj, val=traj)
    ev = SimpleNamespace(
        errors=np.array([0.1, 0.2, 0.05, 0.3]),
        pred=traj.X + 0.01,
        outside=np.array([False, True, False, False]),
        median_and_worst=lambda: {"median": 0, "worst": 3},
    )
    model = SimpleNamespace(eigenvalues=lambda: np.array([0.9, 0.5 + 0.2j, 0.5 - 0.2j]))
    g = np.linspace(lo, hi, 5)
    grid = np.array([[a, b] for a in g[:, 0] for b in g[:, 1]])
    programmed = SimpleNamespace(
        u_star=hi.copy(),
        ss_map=_SSMap(n),
        robust=SimpleNamespace(member_u_star=np.tile(hi, (3, 1)), refused={1: "unstable"})
        if robust
        else None,
    )
    optimum = SimpleNamespace(
        grid_u=grid,
        grid_ok=np.ones(len(grid), bool),
        grid_x=_SSMap(n).numpy(grid) / 50,
        u=hi,
        design="grid",
    )
    verified = SimpleNamespace(u_random=RNG.uniform(lo, hi, (3, m)), optimum=optimum)
    return data, ev, model, programmed, verified, SimpleNamespace(max_time=5.0)


def _run_figures() -> dict[str, Figure]:
    """Every figure function of `ssprog.figures`, on both systems and every objective kind."""
    figs: dict[str, Figure] = {}
    cases = [
        (IFFL(input_high=10.0, dt=0.2, x0=[0.0] * 5), TargetState(3, "max", "x3"), False),
        (IFFL(input_high=10.0, dt=0.2, x0=[0.0] * 5), TargetPoint([3, 4], [1.0, 2.0]), True),
        (IFFL(input_high=10.0, dt=0.2, x0=[0.0] * 5), Ratio(3, 4, "min"), False),
        (
            CombinatorialPromoter(input_low=0.01, dt=25.0, x0=X0_PROMOTER, max_step=0.5),
            TargetState(6),
            False,
        ),
    ]
    for k, (system, objective, robust) in enumerate(cases):
        data, ev, model, programmed, verified, vs = _stage_results(system, robust)
        if k in (0, 3):
            for name, fig in figures.evaluation_figures(system, data, ev, model).items():
                figs[f"{system.name}-{name}"] = fig
        drawn = figures.program_figures(
            system, objective, programmed, verified, vs, data.train.U.mean(1)
        )
        figs |= {f"{system.name}-{type(objective).__name__}-{n}": f for n, f in drawn.items()}
        if k == 0:  # program.sweep_input's table: u1 swept, u0 programmed
            v = np.linspace(0, 10, 20)
            table = pd.DataFrame(
                {"u1": v, "true_objective": v / 4, "predicted_objective": v / 3.8}
                | {"true_best": v / 3.9, "u_star_u0": v / 5, "true_best_u_u0": v / 4.5}
            )
            figs |= figures.sweep_input_figures(system, objective, table, 1)
    return figs


@pytest.mark.parametrize("source", [_plotting_figures, _sweep_figures, _run_figures])
def test_every_figure_is_labelled_and_fits_its_canvas(source):
    figs = source()
    assert figs
    for name, fig in figs.items():
        try:
            check_figure(fig)
        except AssertionError as err:
            raise AssertionError(f"{name}: {err}") from err


def test_every_figure_function_is_covered():
    """A new figure function must be added to this file's renderings."""
    import inspect

    from ssprog.sweeps import figures as sweep_figures

    drawn = {"prediction_figure", "target_response_figure", "landscape_figure"}
    drawn |= {"eigenvalue_figure", "training_curves_figure", "error_by_input_figure"}
    drawn |= {"ensemble_landscape_figure", "metrics_vs_param_figure", "sweep_input_figure"}
    drawn |= {"evaluation_figures", "program_figures", "objective_labels", "sweep_input_figures"}
    for module in (plotting, figures, sweep_figures):
        public = {
            n
            for n, f in inspect.getmembers(module, inspect.isfunction)
            if f.__module__ == module.__name__ and not n.startswith("_")
        }
        assert public - {"wrap"} <= drawn, public - drawn


def _colour_limits(fig: Figure) -> list[tuple[float, float]]:
    cbars = [ax._colorbar for ax in fig.axes if getattr(ax, "_colorbar", None) is not None]
    return [(float(c.mappable.levels[0]), float(c.mappable.levels[-1])) for c in cbars]


def test_target_point_landscape_takes_the_true_scale_and_marks_the_clipping():
    system = IFFL(input_high=10.0, dt=0.2, x0=[0.0] * 5)
    data, _, _, programmed, verified, vs = _stage_results(system, robust=False)
    objective = TargetPoint([3, 4], [1.0, 2.0])
    fig = figures.program_figures(system, objective, programmed, verified, vs, data.train.U[:, 0])[
        "steady_state_landscape.png"
    ]
    true_j = objective.value(verified.optimum.grid_x)
    (limits,) = _colour_limits(fig)  # one colour bar for both panels
    assert limits == pytest.approx((true_j.min(), true_j.max()))
    cbar = next(ax._colorbar for ax in fig.axes if getattr(ax, "_colorbar", None) is not None)
    assert cbar.extend in ("max", "both")  # the model's larger values: clipped, arrowed
    assert "clipped" in cbar.ax.get_ylabel()
    texts = " ".join(t.get_text() for t in _texts(fig))
    assert "x3 = 1" in texts and "x4 = 2" in texts and "x[" not in texts  # names, not indices
    plt.close(fig)


def test_state_values_are_labelled_by_name_and_unit():
    system = IFFL(input_high=10.0, dt=0.2, x0=[0.0] * 5)
    labels = figures.objective_labels(TargetState(3, "max", "x3"), system)
    assert labels["steady"] == "steady-state x3 (a.u.)" and labels["trace"] == "x3(t) (a.u.)"
    promoter = CombinatorialPromoter(input_low=0.01, dt=25.0, x0=[1.0] * 11)
    assert promoter.state_label(6) == "x6 DNA:R (a.u.)" and promoter.input_label(0) == "u0 (a.u.)"


def test_markers_on_the_box_edge_are_drawn_whole_and_on_top():
    fig = plotting.landscape_figure(
        _grid(), _grid().sum(1), _grid().sum(1), np.array([10.0, 0.0]), np.array([10.0, 0.0]),
        ["u0", "u1"], "x3",
    )  # fmt: skip
    for ax in fig.axes[:2]:
        lo, hi = ax.get_xlim()
        assert lo < 0.0 and hi > 10.0  # the box is padded: a marker on its edge is whole
        marks = [ln for ln in ax.get_lines() if ln.get_label() in ("true optimum", "u* (model)")]
        assert len(marks) == 2 and all(not ln.get_clip_on() for ln in marks)
        assert min(ln.get_zorder() for ln in marks) > max(c.get_zorder() for c in ax.collections)
        assert marks[0].get_marker() != marks[1].get_marker()  # told apart where they coincide
    plt.close(fig)


@pytest.mark.slow
def test_a_tiny_runs_figures_pass_the_checks(tiny, monkeypatch, tmp_path):
    """The figures of one real (tiny) job, as the recorder is about to save them."""
    from conftest import compose_config

    from ssprog.pipeline import run_job
    from ssprog.recorder import RunRecorder

    monkeypatch.chdir(tmp_path)
    seen: list[str] = []
    save = RunRecorder.figures

    def checked(self, figs):
        for name, fig in figs.items():
            seen.append(name)
            fig.canvas.draw()
            try:
                check_figure(fig)
            except AssertionError as err:
                raise AssertionError(f"{name}: {err}") from err
        return save(self, {})

    monkeypatch.setattr(RunRecorder, "figures", checked)
    run_job(compose_config(tiny))
    assert {"steady_state_landscape.png", "training_curves.png", "eigenvalues.png"} <= set(seen)


def test_the_sweep_figure_leaves_out_the_true_best_input_where_it_is_not_unique():
    """At u1 = 0 x3 is 0 for every u0: u* ties with the true best at another input, so the
    search's pick (u0 = 10) is not drawn; elsewhere the true best's input is."""
    v = np.linspace(0, 10, 5)
    table = pd.DataFrame(
        {"u1": v, "true_objective": v / 4, "predicted_objective": v / 3.8, "true_best": v / 3.9}
        | {"u_star_u0": v / 5, "true_best_u_u0": np.r_[10.0, v[1:] / 4.5]}
    )
    system = IFFL(input_high=10.0, dt=0.2, x0=[0.0] * 5)
    fig = figures.sweep_input_figures(system, TargetState(3, "max"), table, 1)["sweep_input.png"]
    best_line = fig.axes[1].lines[0].get_ydata()
    assert np.isnan(best_line[0]) and np.allclose(best_line[1:], v[1:] / 4.5)
    plt.close(fig)


def test_a_run_without_figures_logs_the_same_numbers_and_no_png(tiny, monkeypatch, tmp_path):
    """``tracking.figures=false``: nothing drawn or logged under ``figures/``, every metric
    the same as with the figures."""
    from conftest import compose_config
    from runstate import DMDC, artifacts, runs

    from ssprog.pipeline import run_job

    monkeypatch.chdir(tmp_path)
    for flag in ("true", "false"):
        run_job(compose_config([*tiny, *DMDC, f"tracking.figures={flag}"]))
    store = tiny[1].split("=", 1)[1]
    off, on = sorted(runs(store), key=lambda r: r.data.params["tracking.figures"])
    assert off.data.params["tracking.figures"] == "False"
    drawn = {a for a in artifacts(store, on.info.run_id) if a.startswith("figures/")}
    assert {"figures/steady_state_landscape.png", "figures/eigenvalues.png"} <= drawn
    assert not any(a.startswith("figures/") for a in artifacts(store, off.info.run_id))
    assert "programming.json" in artifacts(store, off.info.run_id)

    def numbers(run):
        return {k: v for k, v in run.data.metrics.items() if not k.startswith("time_")}

    assert numbers(off) == numbers(on)
