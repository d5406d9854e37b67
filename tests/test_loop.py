"""The design-test-learn loop (``ssprog-loop``): round data grow by the documented count, an
interrupted round resumes into the same parent, measured data get a next design, bad loop keys
are refused naming the key."""

from __future__ import annotations

import subprocess
import sys

import mlflow
import numpy as np
import pandas as pd
import pytest
from conftest import compose_config
from omegaconf import OmegaConf

import ssprog.pipeline
from ssprog.config.validate import ConfigError, validate
from ssprog.data import step_inputs
from ssprog.data.measured import write_trajectories_csv
from ssprog.loop.cli import with_loop_group
from ssprog.loop.report import objective_error
from ssprog.loop.run import run_loop
from ssprog.loop.settings import loop_key, loop_settings
from ssprog.simulate import rk4, simulate
from ssprog.stages import design
from ssprog.systems import IFFL

FAST = [
    "loop=default",
    "experiment=tiny",
    "model.ensemble=2",
    "loop.max_rounds=2",
    "loop.initial_trajectories=4",
    "loop.n_val=1",
    "loop.n_test=2",
    "loop.n_candidates=16",
    "loop.tol=1e-12",  # never reached: the loop runs max_rounds
    "torch_threads=1",
    "tracking.log_model=false",
    "program.verify.true_grid=3",
    "program.verify.n_refine=0",
    "program.verify.n_random=1",
    "program.max_spectral_radius=10",
    "program.robust=mean",  # lcb favours inputs where the 2 members cross (width ~ 0)
]


def _iffl() -> IFFL:
    return IFFL(input_low=[0.0, 0.0], input_high=[10.0, 10.0], x0=[0.0] * 5)


def _children(store: str, parent: str) -> list:
    client = mlflow.MlflowClient(store)
    exp = client.get_experiment_by_name("ssprog").experiment_id
    return client.search_runs([exp], f"tags.`mlflow.parentRunId` = '{parent}'")


def test_experiments_start_at_x0_and_grow_only_the_training_part():
    system = _iffl()
    base = step_inputs(system, n_trajectories=7, n_steps=6, seed=0)
    new = design.experiments(system, np.array([[1.0, 2.0], [3.0, 4.0]]), 6, substeps=2)
    assert new.X.shape == (2, 6, 5) and np.allclose(new.X[:, 0], system.x0)
    assert np.all(new.U[0] == [1.0, 2.0])
    p0 = design.round_data(base, 7, 1, 2, seed=0)
    p1 = design.round_data(design.concat(base, new), 7, 1, 2, seed=0)
    assert p1.train.n_trajectories == p0.train.n_trajectories + 2
    assert p1.split.val.tolist() == p0.split.val.tolist()  # held-out part never grows
    assert p1.split.test.tolist() == p0.split.test.tolist()
    assert np.array_equal(p1.test.X, p0.test.X)


def test_an_experiment_in_segments_is_one_long_run_cut_into_consecutive_trajectories():
    system, u = _iffl(), np.array([[1.0, 2.0], [3.0, 4.0]])
    one = design.experiments(system, u, 6, substeps=2)
    seg = design.experiments(system, u, 6, substeps=2, segments=3)
    assert seg.X.shape == (6, 6, 5) and seg.U.shape == (6, 5, 2)
    long = simulate(system, np.zeros((2, 5)), u, 15, substeps=2)
    for j in range(2):  # experiment j: trajectories 3j, 3j+1, 3j+2
        parts = seg.X[3 * j : 3 * j + 3]
        assert np.array_equal(parts[0], one.X[j])  # the first segment is the 1-segment record
        assert np.array_equal(np.concatenate([parts[0], parts[1, 1:], parts[2, 1:]]), long[j])
        assert np.all(seg.U[3 * j : 3 * j + 3] == u[j])


def test_experiments_are_simulated_with_the_systems_integrator():
    box = {"input_low": [0.0, 0.0], "input_high": [10.0, 10.0], "x0": [0.0] * 5}
    u = np.array([[1.0, 2.0], [3.0, 4.0]])
    bdf = IFFL(**box, integrator="bdf")
    new = design.experiments(bdf, u, 6)
    x0 = np.zeros((2, 5))
    assert np.array_equal(new.X, simulate(bdf, x0, u, 5))  # the stiff path, not RK4
    assert not np.array_equal(new.X, rk4(bdf, x0, u, 5))
    assert np.allclose(new.X, rk4(bdf, x0, u, 5, substeps=20), rtol=1e-5, atol=1e-8)


def test_objective_error_is_relative_and_nan_where_undefined():
    assert objective_error(1.1, 1.0) == pytest.approx(0.1)
    assert objective_error(-0.5, -1.0) == pytest.approx(0.5)
    assert all(np.isnan(objective_error(*a)) for a in [(1.0, 0.0), (np.nan, 1.0), (1.0, np.inf)])


def test_baselines_add_the_same_count_inside_the_box():
    system = _iffl()
    for strategy in ("random", "sobol"):
        u = [design.baseline_inputs(system, strategy, 3, 0, r) for r in (0, 1)]
        assert all(x.shape == (3, 2) for x in u) and not np.allclose(u[0], u[1])
        assert np.all(np.vstack(u) >= system.input_low) and np.all(
            np.vstack(u) <= system.input_high
        )
    assert design.n_new(2) == 3


def test_most_disputed_skips_tried_inputs():
    system = _iffl()
    cand = np.array([[0.0, 0.0], [5.0, 5.0], [10.0, 10.0]])
    got = design.most_disputed(cand, np.array([3.0, 2.0, 1.0]), 2, cand[:1], system)
    assert got.tolist() == [[5.0, 5.0], [10.0, 10.0]]


def test_exploration_stays_within_its_radius_of_u_star():
    system = _iffl()
    u_star = np.array([2.4, 10.0])
    low, high = design.local_box(system, u_star, 0.1)
    assert low.tolist() == [1.4, 9.0] and high.tolist() == [3.4, 10.0]
    cand = design.sobol_inputs(system, 64, seed=0, box=(low, high))
    assert ((cand >= low) & (cand <= high)).all() and np.ptp(cand[:, 0]) > 1.5
    whole = design.local_box(system, u_star, 1.0)  # radius 1: the whole box, as before
    assert np.array_equal(
        design.sobol_inputs(system, 8, seed=0, box=whole), design.sobol_inputs(system, 8, seed=0)
    )


def test_the_loop_app_selects_the_loop_group():
    assert with_loop_group(["seed=1"]) == ["loop=default", "seed=1"]
    assert with_loop_group(["loop=default", "seed=1"]) == ["loop=default", "seed=1"]
    assert compose_config([]).loop is None  # plain ssprog jobs have no loop


@pytest.mark.parametrize(
    "override, key",
    [
        ("loop.max_rounds=0", "loop.max_rounds"),
        ("loop.tol=0", "loop.tol"),
        ("loop.explore=-1", "loop.explore"),
        ("loop.strategy=greedy", "loop.strategy"),
        ("loop.initial_trajectories=0", "loop.initial_trajectories"),
        ("loop.n_test=0", "loop.n_test"),
        ("loop.n_candidates=0", "loop.n_candidates"),
        ("loop.experiment_segments=0", "loop.experiment_segments"),
        ("loop.next=/no/such/folder/next.csv", "loop.next"),
        ("model.ensemble=1", "model.ensemble"),
    ],
)
def test_bad_loop_keys_are_refused_naming_the_key(override, key):
    with pytest.raises(ConfigError, match=rf"^{key}: "):
        loop_settings(compose_config([*FAST, override]))


def test_unknown_loop_keys_are_refused_naming_the_key():
    cfg = compose_config(FAST)
    cfg.loop = OmegaConf.create({**OmegaConf.to_container(cfg.loop), "round_limit": 3})
    with pytest.raises(ConfigError, match=r"^loop.round_limit: unknown key"):
        loop_settings(cfg)


def test_the_loop_key_ignores_what_does_not_change_the_rounds():
    a = compose_config(FAST)
    same = [["loop.resume=abc"], ["loop.max_rounds=7"], ["loop.tol=0.5"], ["torch_threads=2"]]
    assert all(loop_key(compose_config([*FAST, *ov])) == loop_key(a) for ov in same)
    assert loop_key(compose_config([*FAST, "loop.experiment_segments=1"])) == loop_key(a)
    before = OmegaConf.to_container(a, resolve=False)  # a config of before program.refused_members
    before["program"].pop("refused_members")
    assert loop_key(OmegaConf.create(before)) == loop_key(a)
    for ov in (
        ["seed=1"],
        ["loop.explore=2"],
        ["model.ensemble=3"],
        ["loop.experiment_segments=2"],
        ["program.refused_members=drop"],
    ):
        assert loop_key(compose_config([*FAST, *ov])) != loop_key(a)


@pytest.mark.slow
@pytest.mark.parametrize(
    "strategy, explore, segments", [("program", 1, 1), ("random", 1, 1), ("sobol", 0, 2)]
)
def test_each_round_adds_one_plus_explore_experiments(store, strategy, explore, segments):
    cfg = compose_config(
        [
            *FAST,
            f"tracking.tracking_uri={store}",
            f"loop.strategy={strategy}",
            f"loop.explore={explore}",
            f"loop.experiment_segments={segments}",
        ]
    )
    res = run_loop(cfg)
    assert res.stop == "max_rounds" and len(res.rows) == 2
    assert [r.n_experiments for r in res.rows] == [0, 1 + explore]
    grown = (1 + explore) * segments  # every experiment's segments join the training part
    assert res.rows[1].n_train == res.rows[0].n_train + grown == 4 + grown
    client = mlflow.MlflowClient(store)
    parent = client.get_run(res.parent)
    assert parent.info.status == "FINISHED" and parent.data.tags["loop_stop"] == "max_rounds"
    assert parent.data.tags["loop_rounds"] == "2"
    files = {a.path for d in ("loop", "figures") for a in client.list_artifacts(res.parent, d)}
    assert {"loop/rounds.csv", "loop/rounds.md", "figures/regret_vs_experiments.png"} <= files
    kids = _children(store, res.parent)
    assert sorted(k.data.tags["loop_round"] for k in kids) == ["0", "1"]
    assert all(
        {"regret", "u_star_interval_rel_width", "loop_n_train"} <= set(k.data.metrics) for k in kids
    )
    by_round = {int(k.data.tags["loop_round"]): k.data.metrics for k in kids}
    for row in res.rows:  # the model's error in the objective at u*, from the round's metrics
        m = by_round[row.round]
        want = abs(m["predicted_objective"] - m["true_objective_at_u_star"])
        assert row.obj_err == pytest.approx(want / abs(m["true_objective_at_u_star"]))


@pytest.mark.slow
def test_an_interrupted_round_resumes_into_the_same_parent(store, monkeypatch):
    cfg = [*FAST, f"tracking.tracking_uri={store}"]
    real, calls = ssprog.pipeline._evaluate, []

    def interrupt_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt("test: second round")
        return real(*args, **kwargs)

    monkeypatch.setattr(ssprog.pipeline, "_evaluate", interrupt_second)
    with pytest.raises(KeyboardInterrupt):
        run_loop(compose_config(cfg))
    monkeypatch.setattr(ssprog.pipeline, "_evaluate", real)
    client = mlflow.MlflowClient(store)
    (first,) = [r for r in client.search_runs(["0", "1"]) if "loop_key" in r.data.tags]
    assert first.info.status == "KILLED"
    res = run_loop(compose_config(cfg))
    assert res.parent == first.info.run_id and res.stop == "max_rounds"
    kids = _children(store, res.parent)
    done = sorted(k.data.tags["loop_round"] for k in kids if k.info.status == "FINISHED")
    assert done == ["0", "1"]  # one FINISHED child per round: round 0 was not rerun
    assert sorted(k.info.status for k in kids) == ["FINISHED", "FINISHED", "KILLED"]
    assert client.get_run(res.parent).info.status == "FINISHED"


def test_segments_are_refused_for_measured_data_naming_the_key(tmp_path):
    system = validate(compose_config(FAST)).system
    write_trajectories_csv(step_inputs(system, 8, 30, seed=0), tmp_path / "data.csv")
    cfg = [
        *FAST,
        "dataset=csv",
        f"dataset.generator.path={tmp_path / 'data.csv'}",
        f"loop.next={tmp_path / 'next.csv'}",
    ]
    assert loop_settings(compose_config(cfg)).experiment_segments == 1
    with pytest.raises(ConfigError, match=r"^loop.experiment_segments: applies to simulated"):
        loop_settings(compose_config([*cfg, "loop.experiment_segments=2"]))


@pytest.mark.slow
def test_measured_data_get_the_next_design_and_stop_cleanly(store, tmp_path):
    system = validate(compose_config(FAST)).system
    data = step_inputs(system, n_trajectories=8, n_steps=30, seed=0)
    write_trajectories_csv(data, tmp_path / "data.csv")
    nxt = tmp_path / "next.csv"
    cfg = [
        *FAST,
        f"tracking.tracking_uri={store}",
        "dataset=csv",
        f"dataset.generator.path={tmp_path / 'data.csv'}",
        f"loop.next={nxt}",
    ]
    res = run_loop(compose_config(cfg))
    assert res.stop == "awaiting measurements" and len(res.rows) == 1
    design_df = pd.read_csv(nxt)
    assert list(design_df.columns) == ["experiment", "u0", "u1"] and len(design_df) == 2
    parent = mlflow.MlflowClient(store).get_run(res.parent)
    assert parent.info.status == "FINISHED"
    assert parent.data.tags["loop_stop"] == "awaiting measurements"
    again = run_loop(compose_config(cfg))  # no new measurements: no new round
    assert again.parent == res.parent and len(again.rows) == 1
    assert pd.read_csv(nxt).equals(design_df)
    assert len(_children(store, res.parent)) == 1
    measured = design.experiments(system, design_df[["u0", "u1"]].to_numpy(), 30, substeps=2)
    write_trajectories_csv(design.concat(data, measured), tmp_path / "data.csv")
    third = run_loop(compose_config(cfg))  # the measurements appended: round 1
    assert third.parent == res.parent and [r.n_experiments for r in third.rows] == [0, 2]
    assert third.rows[1].n_train == third.rows[0].n_train + 2


def test_the_console_script_refuses_a_bad_loop_key_in_one_line(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "ssprog.loop.cli",
            "experiment=tiny",
            "model.ensemble=2",
            "loop.strategy=greedy",
            f"tracking.tracking_uri=sqlite:///{tmp_path / 'm.db'}",
            f"hydra.run.dir={tmp_path}",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert proc.returncode == 2
    assert "ssprog-loop: error: loop.strategy: must be one of" in proc.stderr
