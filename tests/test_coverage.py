"""Which test trajectories ask the model to extrapolate in the input (`ssprog.evaluation`)."""

from __future__ import annotations

import numpy as np
import pytest

from ssprog.evaluation import coverage_report, outside_input_hull


def _constant(u: np.ndarray, steps: int = 4) -> np.ndarray:
    return np.repeat(np.asarray(u, float)[:, None], steps, axis=1)


def test_points_outside_the_square_of_training_inputs_are_flagged():
    train = _constant([[0, 0], [1, 0], [0, 1], [1, 1], [0.5, 0.5]])
    test = _constant([[0.5, 0.2], [1.0, 0.5], [1.2, 0.5], [-0.01, 0.3], [0.5, 1.5]])
    assert outside_input_hull(train, test).tolist() == [False, False, True, True, True]


def test_a_triangle_hull_not_its_bounding_box():
    train = _constant([[0, 0], [1, 0], [0, 1]])
    # (0.9, 0.9) is inside the bounding box of the training inputs but outside their hull
    assert outside_input_hull(train, _constant([[0.2, 0.2], [0.9, 0.9]])).tolist() == [False, True]


def test_one_input_is_an_interval_and_a_ramp_counts_if_any_sample_leaves_it():
    train = np.linspace(0, 1, 10)[None, :, None]
    test = np.stack([np.linspace(0.2, 0.8, 10), np.linspace(0.5, 1.1, 10)])[..., None]
    assert outside_input_hull(train, test).tolist() == [False, True]


def test_an_input_held_fixed_in_training_is_checked_on_its_own():
    train = _constant([[0, 3], [1, 3], [2, 3]])
    test = _constant([[0.5, 3], [0.5, 3.5], [2.5, 3]])
    assert outside_input_hull(train, test).tolist() == [False, True, True]


def test_report_splits_the_mean_error_by_the_flags():
    train = _constant([[0, 0], [1, 0], [0, 1], [1, 1]])
    test = _constant([[0.5, 0.5], [0.2, 0.7], [2.0, 2.0]])
    metrics, out = coverage_report(train, test, np.array([0.01, 0.03, 0.2]))
    assert out.tolist() == [False, False, True]
    assert metrics["test_frac_outside_input_hull"] == pytest.approx(1 / 3)
    assert metrics["test_multistep_rel_err_inside_hull"] == pytest.approx(0.02)
    assert metrics["test_multistep_rel_err_outside_hull"] == pytest.approx(0.2)
    metrics, _ = coverage_report(train, test[:2], np.array([0.01, 0.03]))
    assert "test_multistep_rel_err_outside_hull" not in metrics


def test_collinear_training_inputs_fall_back_to_their_bounding_box():
    train = _constant([[0, 0], [1, 1], [2, 2]])  # no 2-D hull
    test = _constant([[1, 1], [2, 0], [3, 3]])
    assert outside_input_hull(train, test).tolist() == [False, False, True]
