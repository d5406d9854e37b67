"""Dataset generation, trajectory-wise split, snapshots and standardisation."""

from __future__ import annotations

import numpy as np
import pytest

from ssprog.data import Standardizer, split_trajectories, step_inputs
from ssprog.data.batches import windows
from ssprog.data.datamodule import TrajectoryDataModule
from ssprog.systems import IFFL


@pytest.fixture
def data():
    return step_inputs(
        IFFL(input_low=0, input_high=10, dt=0.2), n_trajectories=20, n_steps=100, seed=1
    )


def test_step_inputs_shapes_ranges_and_seed(data):
    assert data.X.shape == (20, 100, 5) and data.U.shape == (20, 99, 2)
    assert (data.X[:, 0] >= 0).all() and (data.X[:, 0] <= 10).all()
    assert np.ptp(data.U, axis=1).max() == 0  # one constant input per trajectory
    assert (data.U >= 0).all() and (data.U <= 10).all()
    again = step_inputs(IFFL(input_low=0, input_high=10, dt=0.2), 20, 100, seed=1)
    np.testing.assert_array_equal(again.X, data.X)
    other = step_inputs(IFFL(input_low=0, input_high=10, dt=0.2), 20, 100, seed=2)
    assert not np.allclose(other.X, data.X)


def test_split_is_disjoint_complete_and_seeded():
    s = split_trajectories(100, 10, 50, seed=0)
    assert (len(s.train), len(s.val), len(s.test)) == (40, 10, 50)
    allidx = np.concatenate([s.train, s.val, s.test])
    assert sorted(allidx.tolist()) == list(range(100))
    np.testing.assert_array_equal(split_trajectories(100, 10, 50, seed=0).test, s.test)
    with pytest.raises(ValueError, match="dataset.n_val"):
        split_trajectories(10, 5, 5)


def test_snapshots_pair_consecutive_samples(data):
    xp, xf, up = data.snapshots()
    assert xp.shape == (5, 20 * 99) and up.shape == (2, 20 * 99)
    np.testing.assert_array_equal(xp[:, 1], xf[:, 0])  # same trajectory, next step
    np.testing.assert_array_equal(xp[:, 99], data.X[1, 0])


def test_standardizer_fits_train_only_and_inverts(data):
    train = data.subset(range(10))
    sc = Standardizer.fit(train.X)
    z = sc.transform(train.X)
    np.testing.assert_allclose(z.reshape(-1, 5).mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(z.reshape(-1, 5).std(0), 1, atol=1e-12)
    np.testing.assert_allclose(sc.inverse(sc.transform(data.X)), data.X)
    assert not np.allclose(sc.mean, Standardizer.fit(data.X).mean)


def test_windows_and_datamodule(data):
    xs, us = windows(data, 30)
    assert xs.shape == (20 * 70, 31, 5) and us.shape == (20 * 70, 30, 2)
    sc, su = Standardizer.fit(data.X), Standardizer.fit(data.U)
    dm = TrajectoryDataModule(
        data, data.subset([0, 1]), data.subset([2]), sc, su, window=30, batch_size=64
    )
    z, v = next(iter(dm.train_dataloader()))
    assert z.shape == (64, 31, 5) and v.shape == (64, 30, 2)
    zv, vv, xv = next(iter(dm.val_dataloader()))
    assert zv.shape == (2, 100, 5) and xv.shape == (2, 100, 5)
