"""Markdown reports of fits (generated, never typed): posterior tables, the claims check, LOO."""

from __future__ import annotations

import json

import arviz as az
import numpy as np

from .._registry import MODELS
from ._diagnostics import diagnostics, fixed_entries, reported_summary
from ._meta import UNRECORDED_SOLVER, UNRECORDED_SWITCH

__all__ = ["posterior_table", "fit_header", "loo_table", "fate_table", "vc_at"]

UNITS = {"C": "N/m", "v_inf": "m/s", "vc_length": "m", "C_sink": "s²/kg", "alpha": "rad", "beta": "1",
         "sigma_model": "m", "tau_noise": "s", "sigma_rate": "1", "log_rate": "1"}  # fmt: skip
# the models' own parameters (`Model.own_fields`: name -> (unit, ...)) and sites (dimensionless scales)
UNITS |= {k: v[0] for m in MODELS.values() for k, v in m.own_fields().items()}
UNITS |= {k: "1" for m in MODELS.values() for k in m.sites()}


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def posterior_table(idata: az.InferenceData, truth: dict | None = None) -> str:
    """Mean, sd, 94 % HDI, R-hat and bulk/tail ESS of every calibrated parameter (and the truth)."""
    s = reported_summary(idata)
    head = "| parameter | unit | mean | sd | 94 % HDI | R-hat | ESS bulk | ESS tail |"
    sep = "|---|---|---|---|---|---|---|---|"
    if truth:
        head += " truth | inside |"
        sep += "---|---|"
    rows = [head, sep]
    fixed = dict(zip(s.index, fixed_entries(idata, s)))
    for k in s.index:  # a vector parameter (the hybrid's correction) has one row per entry, e.g. correction[1, 0]
        r = s.loc[k]
        base = k.split("[")[0]
        if fixed[k]:  # a weight the model does not learn: its value, no sampler figures
            rows.append(
                f"| {k} | {UNITS[base]} | {_fmt(r['mean'])} (fixed) | — | — | — | — | — |"
                + (" — | — |" if truth else "")
            )
            continue
        row = (f"| {k} | {UNITS[base]} | {_fmt(r['mean'])} | {_fmt(r['sd'])} | [{_fmt(r['hdi_3%'])}, {_fmt(r['hdi_97%'])}] "
               f"| {r['r_hat']:.3f} | {r['ess_bulk']:.0f} | {r['ess_tail']:.0f} |")  # fmt: skip
        if truth:
            t = truth.get(k) if base == k else None
            row += " — | — |" if t is None else f" {_fmt(t)} | {'yes' if r['hdi_3%'] <= t <= r['hdi_97%'] else 'NO'} |"
        rows.append(row)
    return "\n".join(rows)


def _form(st: dict) -> str:
    """The smooth model's A/B switch and the likelihood's solver of a fit's sampler settings (fits
    made before they were recorded: clipped, diffrax)."""
    if st.get("smooth") in (None, "none"):
        return f", solver {st.get('solver', UNRECORDED_SOLVER)}"
    return f" ({st.get('switch', UNRECORDED_SWITCH)} A/B switch), solver {st.get('solver', UNRECORDED_SOLVER)}"


def _cpu(at) -> str:
    """The cores a fit's wall times had, as the fit recorded them (older fits do not: those ran
    on the 2-core development machine, beside other jobs or not)."""
    n, dev = at.get("cpu_cores"), at.get("chain_devices")
    spread = f", chains on {int(dev)} devices" if dev is not None and int(dev) > 1 else ""
    return f" ({int(n)}-core CPU{spread})" if n is not None else " (cores not recorded)"


def fit_header(idata: az.InferenceData) -> str:
    """Sampler settings, wall times and the diagnostics verdict of one fit."""
    at = idata.posterior.attrs
    st = json.loads(at["sampler"])
    passed, text, _ = diagnostics(idata)
    div = int(np.asarray(idata.sample_stats["diverging"]).sum())
    name = next((k for k in ("n_steps", "num_steps") if k in idata.sample_stats), None)
    steps = None if name is None else float(np.asarray(idata.sample_stats[name]).mean())
    if st.get("sampler", "nuts") == "smc":
        line = (f"tempered SMC, {st['chains']} populations × {st['draws']} particles, seed {st['seed']}, "
                f"smooth {st['smooth']}{_form(st)}, likelihood `{st.get('likelihood', 'iid')}`; {_stages(at)} stages; MAP {at['wall_time_map_s']:.0f} s, "
                f"SMC {at['wall_time_sampling_s']:.0f} s{_cpu(at)}")  # fmt: skip
    else:
        line = (f"{st['chains']} chains × ({st['warmup']} warmup + {st['draws']} draws), seed {st['seed']}, "
                f"smooth {st['smooth']}{_form(st)}, likelihood `{st.get('likelihood', 'iid')}`, target accept {st['target_accept']}; MAP + Laplace {at['wall_time_map_s']:.0f} s, "
                f"NUTS {at['wall_time_nuts_s']:.0f} s{_cpu(at)}; divergences {div}")  # fmt: skip
        if steps is not None:
            line += f"; mean leapfrog steps per draw {steps:.0f}"
    return line + "\n\n" + ("Diagnostics: **passed**" if passed else "Diagnostics: **" + text.splitlines()[0] + "**")


def vc_at(idata: az.InferenceData, h: float) -> tuple[float, float, float]:
    """Posterior median and 94 % interval (3 %, 97 % quantiles) of v_c(h) = v_inf (1 - exp(-h / l)), m/s."""
    post = idata.posterior
    v = (post["v_inf"] * (1 - np.exp(-h / post["vc_length"]))).values.ravel()
    return float(np.median(v)), float(np.quantile(v, 0.03)), float(np.quantile(v, 0.97))


def fate_table(rows: list[dict]) -> str:
    out = ["| f (Hz) | claim | P(surface) | P(equilibrium) | P(bottom) | P(moving at t1) | modal | agrees |",
           "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        out.append(f"| {r['f']:g} | {r['claim']} | {r['p_surface']:.2f} | {r['p_equilibrium']:.2f} | "
                   f"{r['p_bottom']:.2f} | {r['p_moving']:.2f} | {r['modal']} | {'yes' if r['agrees'] else 'no'} |")  # fmt: skip
    return "\n".join(out)


def loo_table(idatas: dict) -> tuple[str, object]:
    """`az.compare` (PSIS-LOO, one trajectory = one observation) of fits keyed by name."""
    cmp = az.compare(idatas, ic="loo", var_name="h")
    out = ["| model | rank | elpd_loo | p_loo | elpd_diff | se | dse | weight | warning |",
           "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, r in cmp.iterrows():
        out.append(f"| {name} | {int(r['rank'])} | {r['elpd_loo']:.1f} | {r['p_loo']:.1f} | {r['elpd_diff']:.1f} | "
                   f"{r['se']:.1f} | {r['dse']:.1f} | {r['weight']:.2f} | {bool(r['warning'])} |")  # fmt: skip
    return "\n".join(out), cmp


def _stages(at) -> str:
    """Tempering stages per SMC population, as text ("7" or "7-9")."""
    n = [len(b) - 1 for b in json.loads(at["smc_betas"])]
    return f"{min(n)}" if min(n) == max(n) else f"{min(n)}-{max(n)}"
