"""Opt-in training speed options (issue 21): windows per epoch, tensor batches, lifts reused;
the default path keeps its batches."""

from __future__ import annotations

import pytest
import torch
from conftest import compose_config
from torch.utils.data import DataLoader, TensorDataset

from ssprog.data import Standardizer, step_inputs
from ssprog.data.batches import TensorBatches, scaled, windows
from ssprog.data.datamodule import TrajectoryDataModule
from ssprog.models.deepdmd import DeepKoopman
from ssprog.systems import IFFL
from ssprog.training.fit import fit_deepdmd


@pytest.fixture(scope="module")
def data():
    return step_inputs(
        IFFL(input_low=0, input_high=10, dt=0.2), n_trajectories=8, n_steps=40, seed=1
    )


def _dm(data, **kw) -> TrajectoryDataModule:
    sc, su = Standardizer.fit(data.X), Standardizer.fit(data.U)
    kw = {"window": 10, "batch_size": 16, "seed": 3, **kw}
    return TrajectoryDataModule(data, data.subset([0]), data.subset([1]), sc, su, **kw)


def _epochs(loader, n: int = 3) -> list[list[list[torch.Tensor]]]:
    return [[[t.clone() for t in batch] for batch in loader] for _ in range(n)]


def _equal(a, b) -> bool:
    return len(a) == len(b) and all(
        len(ea) == len(eb)
        and all(
            torch.equal(x, y)
            for ba, bb in zip(ea, eb, strict=True)
            for x, y in zip(ba, bb, strict=True)
        )
        for ea, eb in zip(a, b, strict=True)
    )


def test_default_batches_are_the_shuffled_dataloaders(data):
    dm = _dm(data)
    loader = dm.train_dataloader()
    assert isinstance(loader, DataLoader)
    # the loader before the options
    ds = TensorDataset(*scaled(*windows(data, 10), dm.x_scaler, dm.u_scaler))
    gen = torch.Generator().manual_seed(3)
    ref = DataLoader(ds, batch_size=16, shuffle=True, generator=gen, num_workers=0)
    assert _equal(_epochs(loader), _epochs(ref))


def test_tensor_batches_equal_the_dataloaders(data):
    loader = _dm(data, tensor_batches=True).train_dataloader()
    assert isinstance(loader, TensorBatches) and len(loader) == len(_dm(data).train_dataloader())
    assert _equal(_epochs(loader), _epochs(_dm(data).train_dataloader()))
    wpe = {"windows_per_epoch": 50}
    assert _equal(
        _epochs(_dm(data, tensor_batches=True, **wpe).train_dataloader()),
        _epochs(_dm(data, **wpe).train_dataloader()),
    )


@pytest.mark.parametrize("tensor_batches", [False, True])
def test_windows_per_epoch_draws_that_many_seeded(data, tensor_batches):
    n_windows = len(windows(data, 10)[0])
    epochs = _epochs(
        _dm(data, windows_per_epoch=50, tensor_batches=tensor_batches).train_dataloader()
    )
    keys = []
    for epoch in epochs:
        z = torch.cat([b[0] for b in epoch])
        assert len(z) == 50 and len(epoch) == 4  # 16 + 16 + 16 + 2
        rows = {tuple(r.flatten().tolist()) for r in z}
        assert len(rows) == 50  # without replacement within an epoch
        keys.append(rows)
    assert keys[0] != keys[1]  # a fresh draw every epoch
    again = _epochs(
        _dm(data, windows_per_epoch=50, tensor_batches=tensor_batches).train_dataloader()
    )
    assert _equal(epochs, again)
    other = _epochs(_dm(data, windows_per_epoch=50, seed=4).train_dataloader())
    assert not _equal(epochs, other)
    many = _epochs(_dm(data, windows_per_epoch=n_windows + 5).train_dataloader(), 1)[0]
    z = torch.cat([b[0] for b in many])
    assert len(z) == n_windows + 5 and len({tuple(r.flatten().tolist()) for r in z}) == n_windows
    with pytest.raises(ValueError, match="trainer.windows_per_epoch"):
        _dm(data, windows_per_epoch=0)


@pytest.mark.parametrize(
    "kw", [{}, {"mixed": "sep_ux", "mixed_inputs": 2}, {"mixed": "sep_xu", "mixed_inputs": 2}]
)
def test_reuse_lifts_gives_the_same_loss_and_gradients(kw):
    torch.manual_seed(0)
    net = DeepKoopman(5, 2, n_lift_x=6, n_lift_u=3, width=16, horizon=5, **kw).double()
    if net.Kxu is not None:
        torch.nn.init.normal_(net.Kxu, std=0.05)
    z, v = torch.randn(7, 6, 5, dtype=torch.float64), torch.randn(7, 5, 2, dtype=torch.float64)
    grads = []
    for reuse in (False, True):
        net.zero_grad()
        terms = net.loss(z, v, reuse_lifts=reuse)
        terms["loss"].backward()
        grads.append((terms, [p.grad.clone() for p in net.parameters()]))
    (a, ga), (b, gb) = grads
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-12, atol=1e-14)
    for x, y in zip(ga, gb, strict=True):
        torch.testing.assert_close(x, y, rtol=1e-10, atol=1e-12)


def test_config_keys_default_off_and_a_fit_with_all_options(data, tmp_path):
    t = compose_config().trainer
    assert (t.windows_per_epoch, t.tensor_batches, t.reuse_lifts) == (None, False, False)
    torch.manual_seed(0)
    net = DeepKoopman(5, 2, n_lift_x=4, n_lift_u=2, width=8, depth=1, horizon=5)
    dm = _dm(data, window=5, windows_per_epoch=40, tensor_batches=True)
    trainer = {"max_epochs": 2, "accelerator": "cpu", "enable_progress_bar": False}
    facts = fit_deepdmd(
        net,
        dm,
        lambda params: torch.optim.Adam(params, lr=1e-3),
        None,
        {**trainer, "reuse_lifts": True},
        ckpt_dir=tmp_path,
    )
    assert facts["epochs"] == 2
