"""How far the DEM reproduces itself: the same (A, f) run in beds poured from different seeds.

Every lab run starts from one settled bed (`seed = 1`), so the 12 training and 9 validation runs
share their grains' initial positions and say nothing about how much a trajectory depends on them.
A replicate campaign pours the bed from another seed (`overrides: {"seed": 2}`, run ids
`lab-s2-A...-f...`) and repeats training points. The distance between a run and its replicate is
the DEM's own run-to-run spread at that point, a floor under any deterministic model's prediction
error: if two runs are independent draws of the same process, a model that predicts their mean
exactly is off from either by RMSE(a - b) / sqrt(2).

Depths are compared as depth changes h(t) - h0 (each bed's settled surface, hence its h0, differs
by a few mm), on the first run's window times inside the span both runs cover.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rise_speed", "replicate_pairs"]


def rise_speed(t, h, t_end: float = 2.0) -> float:
    """Mean rise speed over the first `t_end` s (m/s, positive = rising), from a depth series."""
    t, h = np.asarray(t, float), np.asarray(h, float)
    k = min(int(np.searchsorted(t, t_end)), len(t) - 1)
    return float((h[0] - h[k]) / max(t[k] - t[0], 1e-9))


def replicate_pairs(original, replicates, t_end: float = 2.0) -> list[dict]:
    """Each replicate run against the run of `original` at the same (A, f) (both `TrajectorySet`s).

    Returns one dict per matched pair, in the replicates' order: `A`, `f`, `run_ids` (original,
    replicate), `h0` (both, m), `span` (s compared), `n` (points), `rise_speed` (both, m/s, over the
    first `t_end` s), `rmse` and `max_abs` of the difference of the depth changes (m),
    `floor` = rmse / sqrt(2) (m), `lag1` (lag-1 autocorrelation of that difference at the window
    spacing; NaN below 3 points). A replicate without an original at its (A, f) is left out.
    """
    by_af = {r.design_point: r for r in original.runs}
    rows = []
    for rep in replicates.runs:
        orig = by_af.get(rep.design_point)
        if orig is None:
            continue
        ta, ha = np.asarray(orig.t, float), np.asarray(orig.h, float)
        tb, hb = np.asarray(rep.t, float), np.asarray(rep.h, float)
        span = min(ta[-1], tb[-1])
        m = ta <= span + 1e-12
        da = ha[m] - orig.h0
        db = np.interp(ta[m], tb, hb) - rep.h0
        d = da - db
        lag1 = float(np.corrcoef(d[:-1], d[1:])[0, 1]) if d.size >= 3 and np.std(d) > 0 else float("nan")
        rmse = float(np.sqrt(np.mean(d**2)))
        rows.append({
            "A": float(rep.A), "f": float(rep.f), "run_ids": (orig.run_id, rep.run_id),
            "h0": (float(orig.h0), float(rep.h0)), "span": float(span - ta[0]), "n": int(m.sum()),
            "rise_speed": (rise_speed(ta, ha, t_end), rise_speed(tb, hb, t_end)),
            "rmse": rmse, "max_abs": float(np.max(np.abs(d))), "floor": rmse / float(np.sqrt(2.0)), "lag1": lag1,
        })  # fmt: skip
    return rows
