"""Plots (matplotlib, Agg backend): trajectories and phase diagrams. Kept out of the numerics."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import BoundaryNorm, ListedColormap, SymLogNorm  # noqa: E402

__all__ = ["plot_trajectory", "plot_phase_diagram", "FATE_COLOURS"]

FATE_COLOURS = ("#4c72b0", "#c44e52", "#55a868", "#bbbbbb")  # surface, bottom, equilibrium, moving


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
    v = ds["initial_velocity"].values * 100.0  # cm/s
    lim = float(np.nanmax(np.abs(v))) or 1.0
    # rising speeds are a few cm/s, sinking ones up to metres per second: a symmetric log scale
    # (linear within ±1 cm/s) keeps both visible
    m = ax1.pcolormesh(f, A, v, cmap="RdBu_r", norm=SymLogNorm(linthresh=1.0, vmin=-lim, vmax=lim), shading="nearest")
    ax1.contour(f, A, v, levels=[0.0], colors="k", linewidths=1)
    fig.colorbar(m, ax=ax1, label="initial dh/dt (cm/s), > 0 sinks")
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
