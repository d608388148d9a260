"""`Chains`: a sampler's draws and statistics, leading axes (chain, draw), as NUTS and tempered SMC
both return them."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Chains(NamedTuple):
    """NUTS output, leading axes (chain, draw): `z` (unconstrained sites), `diverging`,
    `num_steps` (leapfrog steps per draw), `accept_prob`, `step_size`, `potential_energy`, `tree_depth`."""

    z: dict
    diverging: np.ndarray
    num_steps: np.ndarray
    accept_prob: np.ndarray
    step_size: np.ndarray
    potential_energy: np.ndarray

    @property
    def tree_depth(self) -> np.ndarray:
        return np.floor(np.log2(np.maximum(self.num_steps, 1))).astype(int) + 1
