"""The plotting module: SI units on every labelled axis, colour-blind-safe fate colours, regimes
and fates named on the figures."""

import re

import numpy as np
import xarray as xr

import sinkrise as sr
from sinkrise import plotting

UNIT = re.compile(r"\((m|s|Hz|m/s|1|N|N/m)\)")


def _labels(fig):
    for ax in fig.axes:
        for text in (ax.get_xlabel(), ax.get_ylabel()):
            if text:
                yield text


def _check_units(fig):
    labels = list(_labels(fig))
    assert labels
    bad = [t for t in labels if not UNIT.search(t)]
    assert not bad, bad


def test_phase_diagram_and_trajectory_have_units_and_named_fates(paper):
    ds = sr.phase_diagram(paper, "derived", np.array([0.05, 0.2]), np.array([2.0, 15.0]), t1=5.0)
    fig = plotting.plot_phase_diagram(ds)
    _check_units(fig)
    ticks = [t.get_text() for ax in fig.axes for t in ax.get_yticklabels()]
    assert set(sr.FATES) <= set(ticks)  # the fate colour bar names every fate
    tr = sr.simulate(0.1, 3.0, 0.5, paper, t1=2.0, n_save=11)
    _check_units(plotting.plot_trajectory(tr.t, tr.h, paper))
    plotting.plt.close("all")


def test_stroke_split_names_the_regimes(paper):
    h = np.linspace(0.07, 0.93, 80)
    sink, rise = sr.per_stroke(h, 0.1, 8.0, paper)
    reg = np.asarray(sr.regime(h, 0.1, 8.0, paper))
    fig = plotting.plot_stroke_split(h, sink, rise, reg, h0=0.5)
    _check_units(fig)
    texts = {t.get_text() for ax in fig.axes for t in ax.texts}
    assert {sr.REGIMES[k] for k in np.unique(reg)} <= texts and len(np.unique(reg)) >= 2
    plotting.plt.close("all")


def test_ppc_plane_and_elasticity_maps_have_units():
    A, f = np.array([0.05, 0.1]), np.array([2.0, 4.0, 6.0])
    z = np.zeros((2, 3))
    ds = xr.Dataset({k: (("amplitude", "frequency"), z + 0.1) for k in
                     ("v_median", "v_q05", "v_q95", "h_eq_median", "p_surface", "p_equilibrium", "p_bottom")},
                    coords={"amplitude": A, "frequency": f}, attrs={"h0": 0.3, "H": 0.6, "variant": "derived",
                                                                    "n_draws": 2})  # fmt: skip
    fig = plotting.plot_ppc_plane(ds, [{"A": 0.1, "f": 4.0, "v_obs": -0.05}])
    _check_units(fig)
    cbars = [ax.get_ylabel() for ax in fig.axes if ax.get_label() == "<colorbar>"]
    assert len(cbars) == 6 and all(cbars)
    E = np.zeros((2, 3, 10))
    sens = xr.Dataset({"elasticity_initial_velocity": (("amplitude", "frequency", "parameter"), E)},
                      coords={"amplitude": A, "frequency": f, "parameter": [f"p{k}" for k in range(10)]},
                      attrs={"variant": "derived", "h0": 0.5})  # fmt: skip
    _check_units(plotting.plot_elasticities(sens))
    plotting.plt.close("all")


def test_fate_colours_are_the_colour_blind_safe_palette():
    okabe_ito = {"#E69F00", "#56B4E9", "#009E73", "#F0E442", "#0072B2", "#D55E00", "#CC79A7", "#BBBBBB"}
    assert set(plotting.FATE_COLOURS) <= okabe_ito and set(plotting.REGIME_COLOURS) <= okabe_ito
    assert len(set(plotting.FATE_COLOURS)) == 4 and len(set(plotting.REGIME_COLOURS)) == 4
