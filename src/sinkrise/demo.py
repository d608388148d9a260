"""`sinkrise demo OUT`: the main job on the bundled DEM data, end to end.

Calibrates a model to the 12 lab DEM runs shipped in `data/dem/lab-trajectories.nc` (multi-start
MAP, then NUTS 2 x (500 + 500), which passes its diagnostics on these runs) and writes into OUT: the posterior (netCDF), posterior predictive maps
over the amplitude-frequency plane in the runs' own set-up with the DEM runs drawn on them,
trajectory bands against each run, a sensitivity map at the posterior median, arviz's trace, pair
and LOO-PIT plots, and `index.html`, one self-contained page that links them and states the
diagnostics. The validation runs are not read (they are for the prediction report only).
"""

from __future__ import annotations

import html
import time
from pathlib import Path

import numpy as np

from ._registry import DEFAULT_MODEL

__all__ = ["BUNDLED", "run_demo"]

BUNDLED = Path(__file__).resolve().parents[2] / "data" / "dem" / "lab-trajectories.nc"


class _Steps:
    """The demo's five steps: a progress bar over them when `progress` (the fit adds NUTS's own bar
    beneath), else one line per step on `log`."""

    def __init__(self, log, progress: bool, total: int = 5):
        self.log, self.bar, self.started = log, None, False
        if progress:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc="demo", unit="step", file=log, leave=True)

    def __call__(self, text):
        """Start the step `text` (the previous one is done); returns its start time."""
        if self.bar is None:
            print(text, file=self.log, flush=True)
        else:
            if self.started:
                self.bar.update(1)
            self.bar.set_description(text.split("] ", 1)[-1][:60])
            self.bar.refresh()
        self.started = True
        return time.perf_counter()

    def close(self):
        if self.bar is not None:
            self.bar.update(self.bar.total - self.bar.n)
            self.bar.close()


def run_demo(out, data_path=BUNDLED, model: str = DEFAULT_MODEL, chains: int = 2, warmup: int = 500, draws: int = 500,
             seed: int = 0, grid: tuple[int, int] = (9, 10), ppc_draws: int = 20, progress: bool = True, log=None,
             force: bool = False, solver: str = "diffrax", map_starts: int = 8, map_steps: int = 400) -> Path:  # fmt: skip
    """Run the demo into the folder `out` (refused if it exists, unless `force`); returns the
    path of its `index.html`. `grid` = (amplitudes, frequencies) of the PPC and sensitivity maps."""
    import sys

    import jax.numpy as jnp

    from . import data as data_mod
    from ._params import Params
    from ._registry import resolve_model
    from .calibration import (
        FIT_PARAMS,
        FitSettings,
        calibrate,
        diagnostics,
        fit_header,
        observed_rise,
        params_from,
        posterior_table,
        ppc_plane,
        runs_of,
        save_idata,
    )
    from .plotting import plot_ppc_plane, plot_run_bands, plt, write_arviz_plots
    from .sensitivity import plot_elasticities, sensitivity_grid

    log = sys.stdout if log is None else log
    out = Path(out)
    if out.exists() and not force:
        raise FileExistsError(f"{out} exists; choose another folder or pass --force")
    resolve_model(model)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}
    _step = _Steps(log, progress)
    t0 = _step(f"[1/5] calibrating `{model}` to {data_path} (MAP, then NUTS {chains} x ({warmup} + {draws}))")
    ts = data_mod.load(data_path)
    settings = FitSettings(variant=model, chains=chains, warmup=warmup, draws=draws, seed=seed, progress=progress,
                           map_starts=map_starts, map_steps=map_steps, solver=solver)  # fmt: skip
    idata = calibrate(ts, settings, data_files=[str(data_path)])
    save_idata(idata, out / "posterior.nc", force=True)
    timings["fit"] = time.perf_counter() - t0
    passed, diag_text, _ = diagnostics(idata)

    t0 = _step("[2/5] posterior predictive over the (A, f) plane and against every run")
    A = np.linspace(0.05, 0.2, grid[0])
    f = np.linspace(2.0, 16.0, grid[1])
    ds = ppc_plane(idata, A, f, t1=20.0, n_draws=ppc_draws)
    runs = [dict(r, v_obs=v) for r, v in zip(runs_of(idata), observed_rise(idata))]
    plot_ppc_plane(ds, runs).savefig(out / "ppc-plane.png", dpi=90)
    plot_run_bands(idata).savefig(out / "ppc-runs.png", dpi=90)
    plt.close("all")
    timings["ppc"] = time.perf_counter() - t0

    t0 = _step("[3/5] sensitivity at the posterior median")
    post = idata.posterior
    theta = {k: jnp.asarray(float(post[k].median())) for k in FIT_PARAMS}
    setup = {k: ds.attrs[k] for k in ("R", "rho_m", "H")}
    p = params_from(theta, Params.paper(**setup))
    sens = sensitivity_grid(p, A, f, h0=float(ds.attrs["h0"]), variant=model,
                            smooth=0.02, t1=20.0)  # fmt: skip
    plot_elasticities(sens, "initial_velocity").savefig(out / "sensitivity.png", dpi=90)
    plt.close("all")
    timings["sensitivity"] = time.perf_counter() - t0

    t0 = _step("[4/5] arviz: trace, pair, posterior and LOO-PIT plots")
    write_arviz_plots(idata, out)
    timings["arviz"] = time.perf_counter() - t0

    _step("[5/5] writing index.html")
    page = _page(idata, model, data_path, passed, diag_text, fit_header(idata), posterior_table(idata), ds, timings)
    (out / "index.html").write_text(page)
    _step.close()
    print(f"wrote {out / 'index.html'}", file=log, flush=True)
    return out / "index.html"


def _page(idata, model, data_path, passed, diag_text, header, table, ds, timings) -> str:
    from . import source_commit

    def fig(name, caption):
        return f'<figure><img src="{name}" alt="{html.escape(caption)}"><figcaption>{html.escape(caption)}</figcaption></figure>'

    verdict = "passed" if passed else "FAILED"
    advice = (
        ""
        if passed
        else (
            "<p>These chains have not converged: for a posterior to trust, run longer (<code>sinkrise demo OUT "
            "--warmup 1000 --draws 1000</code>, or <code>sinkrise calibrate</code>, docs/calibration.md).</p>"
        )
    )
    rows = "".join(f"<li>{html.escape(k)}: {v:.0f} s</li>" for k, v in timings.items())
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>sinkrise demo: {html.escape(model)} on the DEM runs</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}} img{{max-width:100%}}
pre{{background:#f4f4f4;padding:8px;overflow-x:auto}} .bad{{color:#b00}} .ok{{color:#070}}</style></head>
<body>
<h1>sinkrise demo: model <code>{html.escape(model)}</code> calibrated to the DEM runs</h1>
<p>Data: <code>{html.escape(str(data_path))}</code> ({idata.observed_data["h"].shape[0]} runs). Made at commit
<code>{html.escape(source_commit())}</code>. Files: <a href="posterior.nc">posterior.nc</a> (arviz InferenceData).</p>
<h2>Diagnostics: <span class="{"ok" if passed else "bad"}">{verdict}</span></h2>
<p>{html.escape(header)}</p>
<pre>{html.escape(diag_text)}</pre>
{advice}
<h2>Posterior</h2>
<pre>{html.escape(table)}</pre>
<h2>Posterior predictive over the (A, f) plane</h2>
<p>In the runs' own set-up: h0 = {ds.attrs["h0"]:.3g} m, bed depth H = {ds.attrs["H"]:.3g} m; stars are the DEM runs,
coloured on the dh/dt map by their observed initial dh/dt.</p>
{fig("ppc-plane.png", "posterior predictive maps: initial dh/dt, its 90 % width, equilibrium depth, fate probabilities")}
<h2>Trajectories against every run</h2>
{fig("ppc-runs.png", "posterior predictive bands (50 % and 90 %) and the observed depths")}
<h2>Sensitivity at the posterior median</h2>
{fig("sensitivity.png", "elasticity of the initial dh/dt with respect to each parameter")}
<h2>arviz</h2>
{fig("trace.png", "trace plot")}
{fig("pair.png", "pair plot")}
{fig("posterior.png", "posterior marginals (90 % HDI)")}
{fig("loo-pit.png", "LOO-PIT (leave one run out)")}
<h2>Wall time</h2><ul>{rows}</ul>
</body></html>
"""
