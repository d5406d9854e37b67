"""SBML / Antimony systems (`ssprog.systems.sbml`): the translated right-hand side against the
built-in systems and against libroadrunner's own rates, trajectories on the RK4 and CVODE
paths, conservation laws from the stoichiometry, one-line errors naming the file, a bistable
switch written in Antimony, and a whole job on the shipped IFFL file."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import mlflow
import numpy as np
import pytest
from conftest import compose_config
from test_true_stability import SETTINGS, _verify

from ssprog.config.validate import ConfigError, validate
from ssprog.pipeline import run_job
from ssprog.programming.objectives import TargetState
from ssprog.simulate import rk4, simulate
from ssprog.systems.combinatorial_promoter import CombinatorialPromoter
from ssprog.systems.iffl import IFFL
from ssprog.systems.sbml import SBMLError, SBMLSystem, antimony_to_sbml

MODELS = Path(__file__).resolve().parents[1] / "examples" / "models"
IFFL_BOX = {"input_low": 0.0, "input_high": 10.0, "dt": 0.2}
PROMOTER_BOX = {"input_low": 0.01, "input_high": 1.0, "dt": 5.0, "max_step": 0.1}

# Two mutually repressing genes (as `test_true_stability.Toggle`) in a compartment of volume 2,
# so that the kinetic laws (amount / time) are divided by the volume.
TOGGLE = """
model toggle
  compartment cell = 2;
  species x in cell, y in cell;
  x = 0; y = 0;
  J0: -> x; cell * (a / (1 + y^n) + u0);
  J1: x -> ; cell * x;
  J2: -> y; cell * (a / (1 + x^n) + u1);
  J3: y -> ; cell * y;
  a = 4; n = 2; u0 = 0; u1 = 0;
end
"""

# Rules, function definitions, a boundary-species input, piecewise, and a species in amounts
# under a rate rule: every construct the translator handles, checked against roadrunner.
FEATURES = """
function hill(s, K, h)
  s^h / (K^h + s^h)
end
model features
  compartment c1 = 1.5, c2 = 0.5;
  species A in c1, B in c1, C in c2, $S in c1;
  substanceOnly species D in c2;
  A = 1; B = 0.5; C = 0.2; D = 0.3; S = 2;
  total := A + B;
  act := hill(S, K, 2) * total;
  J0: -> A; c1 * act;
  J1: A + S -> 2 B; kf * A * S;
  J2: B -> C; c1 * piecewise(kb, B > 0.4, kb / 2) * B;
  J3: C -> ; c2 * kd * C;
  D' = kD * exp(-C) + sqrt(B) + log10(1 + A) + ln(1 + C) + abs(-B) + max(A, B) - kd * D;
  K = 1.2; kf = 0.3; kb = 0.8; kd = 0.4; kD = 0.1;
end
"""


def _system(path: Path | str, inputs=("u0", "u1"), **keys) -> SBMLSystem:
    return SBMLSystem(str(path), list(inputs), **keys)


def _antimony(tmp_path: Path, text: str, name: str = "model.ant") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _states(rng, low, high, n, m, k=200):
    return rng.uniform(low, high, (k, n)), rng.uniform(0.0, 10.0, (k, m))


@pytest.mark.parametrize(
    ("file", "builtin", "box", "scale"),
    [
        ("iffl.xml", IFFL, IFFL_BOX, 10.0),
        ("combinatorial_promoter.xml", CombinatorialPromoter, PROMOTER_BOX, 2.0),
    ],
)
def test_the_shipped_files_have_the_builtin_rhs(file, builtin, box, scale):
    sbml = _system(MODELS / file, **box)
    ref = builtin(**box)
    assert sbml.state_names == ref.state_names and sbml.input_names == ref.input_names
    assert sbml.default_params == ref.default_params
    x, u = _states(np.random.default_rng(0), 0.0, scale, ref.n_states, 2)
    f = ref.rhs(x, u)
    np.testing.assert_allclose(sbml.rhs(x, u), f, rtol=1e-10, atol=1e-12 * np.abs(f).max())
    assert sbml.rhs(x[0], u[0]).shape == (ref.n_states,)  # unbatched, and broadcast:
    np.testing.assert_allclose(sbml.rhs(x[:3], u[0]), ref.rhs(x[:3], u[0]), rtol=1e-10)
    clone = pickle.loads(pickle.dumps(sbml))  # joblib sweeps send the system to workers
    np.testing.assert_array_equal(clone.rhs(x, u), sbml.rhs(x, u))


@pytest.mark.parametrize("source", ["iffl.xml", "combinatorial_promoter.xml", "toggle", "features"])
def test_the_translated_rhs_equals_roadrunners_rates(source, tmp_path):
    if source == "toggle":
        path, inputs = _antimony(tmp_path, TOGGLE), ("u0", "u1")
    elif source == "features":
        path, inputs = _antimony(tmp_path, FEATURES), ("S", "kf")
    else:
        path, inputs = MODELS / source, ("u0", "u1")
    system = _system(path, inputs, input_low=0.1, input_high=1.0)
    rr = system.roadrunner()
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.uniform(0.05, 3.0, system.n_states)
        u = rng.uniform(0.1, 1.0, system.n_inputs)
        for key, value in zip(system._input_keys, u, strict=True):
            rr.setValue(key, float(value))
        for key, value in zip(system._selections, x, strict=True):
            rr.setValue(key, float(value))
        named = rr.getRatesOfChangeNamedArray()
        ruled = dict(zip(named.colnames, named[0], strict=True))  # "D'": amounts / time
        theirs = [  # d[S]/dt; a rate rule's value (D: in amounts)
            ruled[f"{s}'"] if s in rr.model.getRateRuleSymbols() else rr.getValue(f"{key}'")
            for s, key in zip(system.state_names, system._selections, strict=True)
        ]
        np.testing.assert_allclose(system.rhs(x, u), theirs, rtol=1e-10, atol=1e-13)


def test_iffl_trajectories_on_the_rk4_and_cvode_paths_match_the_builtin():
    ref = IFFL(**IFFL_BOX)
    rng = np.random.default_rng(2)
    x0, u = rng.uniform(0, 10, (20, 5)), rng.uniform(0, 10, (20, 2))
    expected = rk4(ref, x0, u, 50, substeps=2)
    scale = np.abs(expected).max()
    got = simulate(_system(MODELS / "iffl.xml", **IFFL_BOX), x0, u, 50, substeps=2)
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5 * scale)
    # CVODE against RK4 at a step whose own error is well below 1e-5 (h = 0.025)
    fine = rk4(ref, x0, u, 50, substeps=8)
    cvode = simulate(_system(MODELS / "iffl.xml", **IFFL_BOX, integrator="cvode"), x0, u, 50)
    np.testing.assert_allclose(cvode, fine, rtol=1e-5, atol=1e-5 * scale)
    # a zero-order-hold sequence: one CVODE stretch per constant piece
    seq = np.repeat(rng.uniform(0, 10, (3, 5, 2)), 10, axis=1)
    zoh = simulate(_system(MODELS / "iffl.xml", **IFFL_BOX, integrator="cvode"), x0[:3], seq, 50)
    np.testing.assert_allclose(zoh, rk4(ref, x0[:3], seq, 50, substeps=8), rtol=1e-5, atol=1e-4)


def test_events_run_on_the_cvode_path_only_and_each_trajectory_starts_afresh(tmp_path):
    path = _antimony(
        tmp_path,
        "model ev\n  species A = 1;\n  J0: -> A; u;\n  J1: A -> ; k * A;\n"
        "  k = 0.5; u = 1;\n  E1: at (A > 1.5): k = 2;\nend\n",
    )
    with pytest.raises(SBMLError, match="has events: only system.integrator=cvode"):
        _system(path, ("u",))
    system = _system(path, ("u",), input_low=0.1, input_high=3.0, integrator="cvode")
    X = simulate(system, np.ones((2, 1)), np.array([[3.0], [0.4]]), 50, dt=0.2)
    # u = 3: A rises to 1.5, the event sets k = 2, A settles at u / k = 1.5; u = 0.4: no event,
    # A(t) = 0.8 + 0.2 exp(-0.5 t) (with k left at 2 by the first trajectory: 0.2 + 0.8 e^-2t)
    np.testing.assert_allclose(X[:, -1, 0], [1.5, 0.8 + 0.2 * np.exp(-5.0)], rtol=1e-6)


def test_promoter_conservation_laws_come_from_the_stoichiometry():
    sbml = _system(MODELS / "combinatorial_promoter.xml", **PROMOTER_BOX)
    C, ref = sbml.conservation_laws(), CombinatorialPromoter(**PROMOTER_BOX).conservation_laws()
    assert C.shape == ref.shape and (C >= 0).all() and np.array_equal(C, np.round(C))
    assert np.linalg.matrix_rank(np.vstack([C, ref])) == len(ref)  # the same space
    x, u = _states(np.random.default_rng(3), 0.0, 2.0, 11, 2)
    np.testing.assert_allclose(C @ sbml.rhs(x, u).T, 0.0, atol=1e-12)
    assert _system(MODELS / "iffl.xml", **IFFL_BOX).conservation_laws() is None


def test_bad_models_and_ids_fail_with_one_line_naming_the_file(tmp_path):
    bad = tmp_path / "bad.xml"
    bad.write_text("<sbml><model><listOfSpecies><species id=")
    with pytest.raises(SBMLError, match=rf"^system.path: {bad}: not a valid SBML file \(line"):
        _system(bad)
    with pytest.raises(SBMLError, match=r"^system.inputs: .*iffl.xml: unknown id 'k9'") as err:
        _system(MODELS / "iffl.xml", ("u0", "k9"))
    assert "\n" not in str(err.value)
    with pytest.raises(SBMLError, match="'x1' is not a global parameter or boundary species"):
        _system(MODELS / "iffl.xml", ("u0", "x1"))
    empty = _antimony(tmp_path, "model empty\n  species $S = 1;\n  k = 1;\nend\n", "empty.ant")
    with pytest.raises(SBMLError, match=rf"^system.path: {empty}: the model has no floating"):
        _system(empty, ("k",))
    with pytest.raises(SBMLError, match=r"^system.states: .*unknown species 'x9'"):
        _system(MODELS / "iffl.xml", states=["x0", "x9"])
    cfg = compose_config(["system=sbml", f"system.path={bad}"])
    with pytest.raises(ConfigError, match=rf"^system.path: {bad}: not a valid SBML"):
        validate(cfg)  # the job's first step: nothing has run


def test_a_bistable_switch_in_antimony_is_reported_multistable_where_it_is(tmp_path):
    sbml = antimony_to_sbml(TOGGLE)  # also through the converter, as the file path does
    path = tmp_path / "toggle.xml"
    path.write_text(sbml)
    system = _system(path, input_low=0.0, input_high=2.0, dt=0.1)
    np.testing.assert_array_equal(system.x0, [0.0, 0.0])  # the model's initial state
    objective = TargetState(0, "max")
    v = _verify(system, objective, [0.1, 0.0], [3.8, 0.25])  # x wins from (0, 0), y can hold
    assert v.status == "multistable" and len(v.steady_states) == 2
    assert v.x_true[0] > 3.8 and min(s["x"][0] for s in v.steady_states) < 0.5
    v = _verify(system, objective, [2.0, 0.0], [6.0, 0.7])  # monostable: programmed
    assert v.status == "ok" and len(v.steady_states) == 1 and np.isfinite(v.regret)
    assert v.steady_states[0]["initial_states_reaching_it"] == SETTINGS.n_initial_states


@pytest.mark.slow
def test_a_job_on_the_sbml_iffl_file_runs_end_to_end(store):
    """``system=sbml`` (its default: the shipped IFFL file) as a whole job: FINISHED, verified,
    with the data simulated from the translated rhs and ``system.outputs`` (a species and a
    reaction rate) reported at u* in ``programming.json``."""
    cfg = compose_config(["experiment=tiny", "model=dmdc", f"tracking.tracking_uri={store}"])
    cfg.system = compose_config(["system=sbml", "system.outputs=[x3,P3]"]).system
    run_job(cfg)
    client = mlflow.MlflowClient(store)
    (run,) = client.search_runs([client.get_experiment_by_name("ssprog").experiment_id])
    assert run.info.status == "FINISHED" and run.data.tags["program_status"] == "ok"
    assert "ssprog.systems.sbml.SBMLSystem" in run.data.params.values()  # the system group
    assert np.isfinite(run.data.metrics["regret"]) and run.data.metrics["regret"] >= 0
    report = client.download_artifacts(run.info.run_id, "programming.json")
    out = json.loads(Path(report).read_text())["outputs"]
    x3 = json.loads(Path(report).read_text())["true_steady_state_at_u_star"][3]
    assert out["names"] == ["x3", "P3"] and out["true_at_u_star"]["x3"] == pytest.approx(x3)
    # at the true steady state x3's production rate P3 equals its decay delta3 * x3 = x3
    assert out["true_at_u_star"]["P3"] == pytest.approx(x3, rel=1e-6)
    assert run.data.metrics["true_P3_at_u_star"] == pytest.approx(out["true_at_u_star"]["P3"])
