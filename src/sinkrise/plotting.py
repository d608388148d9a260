"""Plots (matplotlib, Agg backend): trajectories and phase diagrams. Kept out of the numerics."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
from typing import TYPE_CHECKING  # noqa: E402

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap, SymLogNorm  # noqa: E402

if TYPE_CHECKING:  # annotations only: plotting imports neither at run time
    import arviz as az
    import xarray as xr

__all__ = ["plot_trajectory", "plot_phase_diagram", "plot_ppc_plane", "plot_run_bands", "plot_elasticities",
           "plot_stroke_split", "write_arviz_plots", "FATE_COLOURS", "REGIME_COLOURS"]  # fmt: skip

# Okabe & Ito's colour-blind-safe palette: surface, bottom, equilibrium, moving (the order of FATES)
FATE_COLOURS = ("#0072B2", "#D55E00", "#009E73", "#BBBBBB")
REGIME_COLOURS = ("#56B4E9", "#E69F00", "#CC79A7", "#F0E442")  # A, BI, BII, BIII (the order of REGIMES)


def plot_trajectory(t, h, params=None, title: str = "", ax=None):
    """Depth h(t) with the surface and bottom limits (depth increases downwards)."""
    fig, ax = (ax.figure, ax) if ax is not None else plt.subplots(figsize=(5, 3.5))
    ax.plot(t, h, lw=1.8)
    if params is not None:
        ax.axhline(float(params.R), color="k", ls=":", lw=1, label="surface (h = R)")
        ax.axhline(float(params.H - params.R), color="k", ls="--", lw=1, label="bottom (h = H - R)")
        ax.legend(loc="best", fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("t (s)")
    ax.set_ylabel("depth h (m)")
    ax.set_title(title)
    fig.tight_layout()
    return fig


def plot_phase_diagram(ds, title: str | None = None):
    """Two panels: initial vertical velocity (the paper's Fig. 3) and fate over (A, f)."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    f = ds["frequency"].values
    A = ds["amplitude"].values
    v = ds["initial_velocity"].values  # m/s
    lim = float(np.nanmax(np.abs(v))) or 1.0
    # rising speeds are a few cm/s, sinking ones up to metres per second: a symmetric log scale
    # (linear within ±0.01 m/s) keeps both visible
    m = ax1.pcolormesh(f, A, v, cmap="RdBu_r", norm=SymLogNorm(linthresh=0.01, vmin=-lim, vmax=lim), shading="nearest")
    if np.nanmin(v) < 0 < np.nanmax(v):
        ax1.contour(f, A, v, levels=[0.0], colors="k", linewidths=1)
    fig.colorbar(m, ax=ax1, label="initial dh/dt (m/s), > 0 sinks")
    ax1.set_xlabel("f (Hz)")
    ax1.set_ylabel("A (m)")
    fates = ds.attrs["fates"].split(",")
    cmap = ListedColormap(FATE_COLOURS)
    m2 = ax2.pcolormesh(f, A, ds["fate"].values, cmap=cmap, norm=BoundaryNorm(np.arange(-0.5, 4), 4), shading="nearest")
    cb = fig.colorbar(m2, ax=ax2, ticks=range(4))
    cb.ax.set_yticklabels(fates)
    ax2.set_xlabel("f (Hz)")
    fig.suptitle(title or f"{ds.attrs['variant']} variant, h0 = {ds.attrs['h0']} m, t1 = {ds.attrs['t1']} s")
    fig.tight_layout()
    return fig


def _overlay(ax, runs, cmap=None, vmin=None, vmax=None):
    """The observed runs as stars; where a run has `v_obs` and a colour scale is given, filled on
    that scale (the panel's own)."""
    for r in runs:
        if cmap is not None and r.get("v_obs") is not None:
            ax.scatter([r["f"]], [r["A"]], c=[r["v_obs"]], cmap=cmap, vmin=vmin, vmax=vmax, marker="*", s=220,
                       edgecolors="k", linewidths=0.8, zorder=3)  # fmt: skip
        else:
            ax.plot(r["f"], r["A"], "k*", ms=9, mec="w")


def plot_ppc_plane(ds: xr.Dataset, runs=()):
    """Maps: initial velocity (median and 90 % width), P(surface), P(equilibrium), P(bottom), h_eq."""
    f, A = ds["frequency"].values, ds["amplitude"].values
    fig, axes = plt.subplots(2, 3, figsize=(13, 7), sharex=True, sharey=True)
    panels = [
        ("v_median", "median initial dh/dt (m/s)", "RdBu_r"),
        (None, "90 % width of initial dh/dt (m/s)", "viridis"),
        ("h_eq_median", "median equilibrium depth (m)", "cividis"),
        ("p_surface", "P(surface)", "Blues"),
        ("p_equilibrium", "P(equilibrium)", "Greens"),
        ("p_bottom", "P(bottom)", "Reds"),
    ]
    for ax, (name, title, cmap) in zip(axes.ravel(), panels):
        values = (ds["v_q95"] - ds["v_q05"]).values if name is None else ds[name].values
        kw = {"vmin": 0, "vmax": 1} if name and name.startswith("p_") else {}
        if name == "v_median":
            lim = float(np.nanquantile(np.abs(values), 0.98)) or 1.0
            kw = {"vmin": -lim, "vmax": lim}
        m = ax.pcolormesh(f, A, values, cmap=cmap, shading="nearest", **kw)
        fig.colorbar(m, ax=ax, label=title if "(m" in title else "probability (1)")
        if name == "v_median":
            _overlay(ax, runs, cmap, kw["vmin"], kw["vmax"])
        else:
            _overlay(ax, runs)
        if not np.isfinite(values).any():
            ax.text(0.5, 0.5, "no equilibrium anywhere" if (name or "").startswith("h_eq") else "no data",
                    transform=ax.transAxes, ha="center", va="center", fontsize=11)  # fmt: skip
        ax.set_title(title, fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("f (Hz)")
    for ax in axes[:, 0]:
        ax.set_ylabel("A (m)")
    setup = f"h0 = {ds.attrs['h0']:.3g} m" + (f", bed H = {ds.attrs['H']:.3g} m" if "H" in ds.attrs else "")
    fig.suptitle(f"posterior predictive ({ds.attrs['variant']}, {setup}, {ds.attrs['n_draws']} draws); "
                 "★ observed runs (on the dh/dt map: coloured by their observed initial dh/dt)")  # fmt: skip
    fig.tight_layout()
    return fig


def plot_run_bands(idata: az.InferenceData):
    """Posterior predictive bands (median, 50 % and 90 %) of h(t) against each observed run."""
    from .calibration import observation_times, runs_of

    runs = runs_of(idata)
    t, mask = observation_times(idata)
    pp = idata.posterior_predictive["h"].stack(sample=("chain", "draw")).transpose("sample", ...).values
    obs = idata.observed_data["h"].values
    n = len(runs)
    cols = min(3, n)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False)
    for k, (ax, r) in enumerate(zip(axes.ravel(), runs)):
        m = mask[k]
        q = np.quantile(pp[:, k, m], [0.05, 0.25, 0.5, 0.75, 0.95], axis=0)
        ax.fill_between(t[k, m], q[0], q[4], alpha=0.25, label="90 %")
        ax.fill_between(t[k, m], q[1], q[3], alpha=0.4, label="50 %")
        ax.plot(t[k, m], q[2], lw=1.5, label="median")
        ax.plot(t[k, m], obs[k, m], "k.", ms=3, label="observed")
        ax.invert_yaxis()
        ax.set_title(f"{r['run_id']}: A={r['A']:g} m, f={r['f']:g} Hz", fontsize=9)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("h (m)")
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    axes.ravel()[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_elasticities(ds: xr.Dataset, output: str = "initial_velocity"):
    """One map per parameter of the elasticity d ln y / d ln theta of `output`."""
    names = list(ds["parameter"].values)
    fig, axes = plt.subplots(2, 5, figsize=(17, 6), sharex=True, sharey=True)
    f, A = ds["frequency"].values, ds["amplitude"].values
    E = ds[f"elasticity_{output}"].values
    lim = float(np.nanquantile(np.abs(E), 0.95)) if np.isfinite(E).any() else 1.0
    for k, ax in enumerate(axes.ravel()):
        m = ax.pcolormesh(f, A, E[..., k], cmap="PuOr", vmin=-lim, vmax=lim, shading="nearest")
        ax.set_title(names[k], fontsize=10)
        fig.colorbar(m, ax=ax, label="elasticity (1)")
    for ax in axes[-1]:
        ax.set_xlabel("f (Hz)")
    for ax in axes[:, 0]:
        ax.set_ylabel("A (m)")
    fig.suptitle(f"elasticity d ln({output}) / d ln(theta), {ds.attrs['variant']} variant, h0 = {ds.attrs['h0']} m")
    fig.tight_layout()
    return fig


def plot_stroke_split(h, sink, rise, regime, h0=None, title: str = ""):
    """The per-stroke split along depth (Eq. EoM: dh/dt = (omega / pi)(Delta h_sink - Delta h_rise)):
    Delta h_sink, Delta h_rise and their difference in m per stroke against depth h (m), beside a
    strip of the regime (A, BI, BII, BIII) at each depth. Returns the figure."""
    from ._stroke import REGIMES

    h, sink, rise, regime = (np.asarray(x) for x in (h, sink, rise, regime))
    fig, (ax, strip) = plt.subplots(1, 2, figsize=(6.5, 3.8), gridspec_kw={"width_ratios": [1, 0.25]}, sharey=True)
    ax.plot(sink, h, color=FATE_COLOURS[1], label="Δh_sink")
    ax.plot(rise, h, color=FATE_COLOURS[0], label="Δh_rise")
    ax.plot(sink - rise, h, "k", lw=1, label="Δh_sink − Δh_rise (> 0 sinks)")
    ax.axvline(0, color="0.6", lw=0.8)
    if h0 is not None:
        ax.axhline(h0, color="0.6", ls=":", lw=0.8, label="h0")
    ax.set_xlabel("per stroke (m)")
    ax.set_ylabel("depth h (m)")
    ax.invert_yaxis()
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=10)
    cmap = ListedColormap(REGIME_COLOURS)
    strip.pcolormesh([0.0, 1.0], h, np.repeat(regime[:, None], 2, axis=1), cmap=cmap,
                     norm=BoundaryNorm(np.arange(-0.5, 4), 4), shading="nearest")  # fmt: skip
    for k, name in enumerate(REGIMES):
        if (regime == k).any():
            strip.text(0.5, float(np.median(h[regime == k])), name, ha="center", va="center")
    strip.set_xticks([])
    strip.set_title("regime", fontsize=10)
    fig.tight_layout()
    return fig


def write_arviz_plots(idata: az.InferenceData, out) -> list:
    """arviz's own plots of a posterior, written into the folder `out` as `trace.png`, `pair.png`,
    `posterior.png` (marginals with 90 % HDIs) and,
    where the fit has per-run log-likelihoods and posterior predictive depths (a trajectory fit),
    `loo-pit.png` (LOO-PIT over every observed point, `calibration.loo_pit_inputs`). Returns the
    paths written."""
    import warnings
    from pathlib import Path

    import arviz as az

    from .calibration import VAR_NAMES, loo_pit_inputs

    out = Path(out)
    post = idata.posterior
    names = [k for k in VAR_NAMES if k in post]
    n = post.sizes["chain"] * post.sizes["draw"]
    paths = []
    with warnings.catch_warnings():
        # arviz 0.23 calls a matplotlib API that matplotlib 3.11 deprecates; not this code's
        warnings.filterwarnings("ignore", message=".*alias_mapping to normalize_kwargs", category=DeprecationWarning)
        az.plot_trace(idata, var_names=names)
        plt.gcf().savefig(out / "trace.png", dpi=70)
        paths.append(out / "trace.png")
        az.plot_pair(idata, var_names=names[:6], kind="kde" if n >= 200 else "scatter", marginals=True)
        plt.gcf().savefig(out / "pair.png", dpi=60)
        paths.append(out / "pair.png")
        az.plot_posterior(idata, var_names=names, hdi_prob=0.9)
        plt.gcf().savefig(out / "posterior.png", dpi=60)
        paths.append(out / "posterior.png")
        if "log_likelihood" in idata.groups() and "posterior_predictive" in idata.groups():
            az.plot_loo_pit(**loo_pit_inputs(idata))
            plt.gcf().savefig(out / "loo-pit.png", dpi=80)
            paths.append(out / "loo-pit.png")
    plt.close("all")
    return paths
