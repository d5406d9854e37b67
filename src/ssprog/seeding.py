"""One seed for every random-number generator a job draws from, without importing Lightning."""

from __future__ import annotations

import os
import random

import numpy as np
import torch


def seed_everything(seed: int) -> int:
    """Seed Python's `random`, numpy's global generator and torch's, and set the environment
    that Lightning's ``seed_everything(seed, workers=True)`` sets (``PL_GLOBAL_SEED``,
    ``PL_SEED_WORKERS``): the same state as that call, so a Lightning fit draws the same."""
    seed = int(seed)
    os.environ["PL_GLOBAL_SEED"] = str(seed)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    os.environ["PL_SEED_WORKERS"] = "1"
    return seed
