"""Synthetic trajectories from the EoM itself, with the truth recorded (for recovery tests and SBC)."""

from __future__ import annotations

import json

import numpy as np

from ._params import Params, SaturatingVc
from ._simulate import simulate
from .data import Run, TrajectorySet

__all__ = ["TRUTH", "DEFAULT_RUNS", "make_synthetic"]

# A known truth near (but not at) the paper's values.
TRUTH = {"C": 1600.0, "v_inf": 4.0, "vc_length": 0.25, "C_sink": 1.5e-4, "alpha": 0.6, "beta": 0.3}
# (A m, f Hz, h0 m): rising, sinking and equilibrating runs.
DEFAULT_RUNS = [(0.1, 3.0, 0.5), (0.1, 12.0, 0.5), (0.15, 6.0, 0.5), (0.2, 4.0, 0.4), (0.08, 15.0, 0.3)]


def make_synthetic(truth: dict = TRUTH, runs=DEFAULT_RUNS, noise: float = 0.002, t1: float = 10.0,
                   n_obs: int = 21, seed: int = 0, variant: str = "derived", smooth: float | None = 0.02,
                   base: Params | None = None) -> TrajectorySet:  # fmt: skip
    """Simulate each (A, f, h0) of `runs` at parameters `truth`, observe n_obs equally spaced depths
    on [0, t1] (cut at the first boundary hit) with Gaussian noise `noise` (m)."""
    base = Params.paper() if base is None else base
    p = Params(R=base.R, rho_m=base.rho_m, rho_b=base.rho_b, H=base.H, g=base.g, C=truth["C"],
               C_sink=truth["C_sink"], alpha=truth["alpha"], beta=truth["beta"], eta=base.eta,
               vc=SaturatingVc(v_inf=truth["v_inf"], length=truth["vc_length"]))  # fmt: skip
    rng = np.random.default_rng(seed)
    out = []
    for k, (A, f, h0) in enumerate(runs):
        tr = simulate(A, f, h0, p, variant=variant, smooth=smooth, t1=t1, n_save=n_obs)
        t, h = np.asarray(tr.t), np.asarray(tr.h)
        keep = t <= float(tr.event_time)
        keep[0] = True
        t, h = t[keep], h[keep]
        noisy = np.clip(h + noise * rng.standard_normal(h.size), 1e-3, None)
        noisy[0] = h0
        out.append(Run(run_id=f"syn{k}-A{A:g}-f{f:g}", A=A, f=f, h0=h0, R=float(base.R), rho_m=float(base.rho_m),
                       H=float(base.H), source="synthetic", t=t, h=noisy, sigma=None,
                       provenance=json.dumps({"fate": tr.fate_name, "seed": seed})))  # fmt: skip
    attrs = {"truth": truth, "noise_m": noise, "variant": variant, "smooth": smooth, "seed": seed}
    return TrajectorySet(out, attrs).validate()
