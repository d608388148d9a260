"""Resistance-force analysis of DEM runs: direct estimates of C and v_c(h).

Per stroke (between consecutive turning points of x = A sin wt), from the logged horizontal
force on the AO:

- the peak resistance |F_x| and the mean depth: the paper's F_R,max = C h (observation 3) gives C
  as the least-squares slope through the origin over the strokes below v_c;
- the speed at which the resistance stops growing (observation 4). Below v_c, F_R = (Ch/2)(1 + sin wt)
  grows with a slope proportional to the speed, rising until mid-stroke; above v_c it stays constant
  over -tau < t < tau. The onset of that plateau is the first time before mid-stroke at which the
  smoothed slope d|F_x|/dt falls below `plateau` (50 %: a centred smoothing window is then half on
  the plateau) of its running maximum; the AO speed there,
  |v|, estimates v_c at that depth. The drop must last `hold_s` (3 ms) to count. A stroke without
  such a drop says only v_c > A w (censored).

The first stroke is skipped (the AO starts impulsively from rest in a static bed).
"""

from __future__ import annotations

import numpy as np

__all__ = ["stroke_table", "fit_C", "vc_estimates", "ao_tables", "speed_exponent", "force_estimates"]


def _smooth(x, n):
    if n <= 1:
        return x
    kernel = np.ones(n) / n
    return np.convolve(x, kernel, mode="same")


def stroke_table(series: dict, amplitude: float, frequency: float, plateau: float = 0.5, smooth_s: float = 0.005,
                 hold_s: float = 0.003):  # fmt: skip
    """One row per stroke: start/end time (s), mean depth (m), peak |F_x| (N), v_c estimate (m/s,
    NaN when censored) and whether it is censored. Returns a dict of arrays."""
    t, fx, depth = (np.asarray(series[k], float) for k in ("t", "fx", "depth"))
    w = 2 * np.pi * frequency
    dt = float(np.median(np.diff(t)))
    F = _smooth(np.abs(fx), max(1, int(round(smooth_s / dt))))
    k_max = int(np.floor((w * t[-1] - np.pi / 2) / np.pi))
    rows = {k: [] for k in ("t_start", "t_end", "depth", "F_max", "vc", "censored")}
    for k in range(1, k_max):
        t0, t1 = (np.pi / 2 + k * np.pi) / w, (np.pi / 2 + (k + 1) * np.pi) / w
        sel = (t >= t0) & (t < t1)
        if sel.sum() < 10:
            continue
        Fs, ts = F[sel], t[sel]
        t_mid = 0.5 * (t0 + t1)
        first_half = ts < t_mid
        slope = np.gradient(Fs[first_half], ts[first_half])
        running = np.maximum.accumulate(slope)
        # ignore the first quarter of the half stroke, where the slope starts from zero, and
        # require the drop to last `hold_s` so that force noise does not count as a plateau
        start = ts[first_half] > t0 + 0.25 * (t_mid - t0)
        low = start & (running > 0) & (slope < plateau * running)
        n_hold = max(1, int(round(hold_s / dt)))
        held = (
            np.convolve(low.astype(float), np.ones(n_hold), mode="full")[n_hold - 1 : n_hold - 1 + low.size] >= n_hold
        )
        drop = np.zeros_like(low)
        drop[: low.size - n_hold + 1] = held[n_hold - 1 :] if n_hold > 1 else held
        censored = not drop.any()
        i_pl = int(np.argmax(drop))
        rows["t_start"].append(t0)
        rows["t_end"].append(t1)
        rows["depth"].append(float(depth[sel].mean()))
        rows["F_max"].append(float(np.abs(fx[sel]).max()))
        rows["vc"].append(np.nan if censored else float(abs(amplitude * w * np.cos(w * ts[first_half][i_pl]))))
        rows["censored"].append(bool(censored))
    return {k: np.asarray(v) for k, v in rows.items()}


def fit_C(tables) -> tuple[float, float]:
    """C (N/m) and its standard error from F_max = C h over the strokes whose force grows through
    the whole stroke (the censored ones: A w below v_c). Above v_c the end-of-stroke force is only
    C h (1 - sin w tau) (Eq. ResForce), so those strokes are left out."""
    h = np.concatenate([tb["depth"][tb["censored"]] for tb in tables])
    F = np.concatenate([tb["F_max"][tb["censored"]] for tb in tables])
    if h.size == 0:
        raise ValueError("no stroke below v_c: C cannot be estimated from these runs")
    C = float(np.sum(F * h) / np.sum(h * h))
    resid = F - C * h
    se = float(np.sqrt(np.sum(resid**2) / max(1, len(h) - 1) / np.sum(h * h)))
    return C, se


def vc_estimates(tables, bins=(0.0, 0.15, 0.25, 0.35, 1.0)):
    """Median v_c (m/s) of the uncensored strokes in depth bins: (bin centres, medians, counts)."""
    h = np.concatenate([tb["depth"] for tb in tables])
    v = np.concatenate([tb["vc"] for tb in tables])
    ok = np.isfinite(v)
    centres, med, n = [], [], []
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = ok & (h >= lo) & (h < hi)
        centres.append(0.5 * (lo + hi))
        med.append(float(np.median(v[sel])) if sel.any() else np.nan)
        n.append(int(sel.sum()))
    return np.array(centres), np.array(med), np.array(n)


def ao_tables(ao_path) -> list[tuple[str, float, float, dict]]:
    """(run id, A, f, `stroke_table`) of every run of an AO-series file (`*-ao.nc`)."""
    import json

    import xarray as xr

    with xr.open_dataset(ao_path, engine="h5netcdf") as ds:
        meta = json.loads(ds.attrs["meta"])
        out = []
        for i, rid in enumerate(str(x) for x in ds["run_id"].values):
            sel = ds["run"].values == i
            series = {k: ds[k].values[sel] for k in ("t", "fx", "depth")}
            A, f = meta[rid]["A"], meta[rid]["f"]
            out.append((rid, A, f, stroke_table(series, A, f)))
    return out


def speed_exponent(tables, v_max: float = 5.1) -> tuple[float, float, float, int]:
    """The speed dependence of the peak resistance: ordinary least squares, over the runs with
    A w <= `v_max` (m/s, below the lab runs' fluidisation), of each run's mean log(F_max / h) over
    its strokes on log(A w). Returns (exponent n, its standard error, C at A w = 1 m/s in N/m,
    number of runs): the `speed` model's n_speed and C as the force data give them."""
    x, y = [], []
    for _, A, f, tb in tables:
        v = A * 2 * np.pi * f
        ok = np.isfinite(tb["F_max"]) & (tb["depth"] > 0)
        if v <= v_max and ok.any():
            x.append(np.log(v))
            y.append(float(np.mean(np.log(tb["F_max"][ok] / tb["depth"][ok]))))
    x, y = np.asarray(x), np.asarray(y)
    if x.size < 3:
        raise ValueError(f"need at least 3 runs with A w <= {v_max} m/s, got {x.size}")
    (n, c0), cov = np.polyfit(x, y, 1, cov=True)
    return float(n), float(np.sqrt(cov[0, 0])), float(np.exp(c0)), int(x.size)


def force_estimates(ao_path, bins=(0.0, 0.15, 0.25, 0.35, 0.6)):
    """The DEM's own resistance estimates from an AO-series file: (C, its se, [(depth lo, hi,
    median v_c, strokes)] per depth bin with data, number of strokes)."""
    tables = [tb for *_, tb in ao_tables(ao_path)]
    C, se = fit_C(tables)
    _, med, n = vc_estimates(tables, bins=bins)
    rows = [(lo, hi, m, k) for lo, hi, m, k in zip(bins[:-1], bins[1:], med, n) if k > 0]
    return C, se, rows, sum(len(t["depth"]) for t in tables)
