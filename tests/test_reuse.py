"""`--reuse` reads a saved fit only where it stands for the one asked (`reuse_mismatch`,
`reusable_fit`): the same settings, runs and data, at least as many chains and draws."""

from __future__ import annotations

import dataclasses
import json

import arviz as az
import numpy as np
import pytest

import sinkrise as sr
from sinkrise.calibration import (
    FIT_ENGINE,
    FitSettings,
    constant_data,
    file_sha256,
    fit_provenance,
    make_batch,
    reusable_fit,
    reuse_mismatch,
)
from sinkrise.data import load, save
from sinkrise.synthetic import make_synthetic

RUNS = [(0.1, 3.0, 0.5), (0.15, 5.0, 0.4)]


def _saved_fit(settings: FitSettings, data_file, drop=()):
    """An InferenceData with the provenance `calibrate` writes for `settings` and the runs of
    `data_file` (no sampling): what a saved fit records about how it was made."""
    base = sr.Params.paper()
    ts = load(data_file)
    idata = az.from_dict(posterior={"C": np.full((settings.chains, 3), 1000.0)})
    idata.add_groups(constant_data=constant_data(base, make_batch(ts, base), [r.run_id for r in ts.runs]))
    recorded = {k: v for k, v in dataclasses.asdict(settings).items() if k not in drop}
    idata.posterior.attrs.update(sampler=json.dumps(recorded), fit_engine=FIT_ENGINE,
                                 data_sha256=json.dumps({str(data_file): file_sha256(data_file)}))  # fmt: skip
    return idata


@pytest.fixture
def data_file(tmp_path):
    path = tmp_path / "runs.nc"
    save(make_synthetic(runs=RUNS, n_obs=9, seed=3), path)
    return path


def test_a_fit_stands_for_the_same_settings_or_shorter_chains(data_file):
    made = FitSettings(chains=2, warmup=600, draws=600, map_starts=8, seed=1, progress=False)
    idata = _saved_fit(made, data_file)
    ids = [r.run_id for r in load(data_file).runs]
    assert reuse_mismatch(idata, made, ids, [data_file]) is None
    # fewer chains, draws or MAP starts asked, or another progress bar: the saved fit serves
    shorter = dataclasses.replace(made, chains=1, warmup=200, draws=200, map_starts=4, progress=True)
    assert reuse_mismatch(idata, shorter, ids, [data_file]) is None


@pytest.mark.parametrize(
    ("change", "said"),
    [
        ({"draws": 1000}, "draws 600 < 1000 asked"),
        ({"warmup": 601, "chains": 4}, "chains 2 < 4 asked; warmup 600 < 601 asked"),
        ({"seed": 0}, "seed 1, asked 0"),
        ({"variant": "paper"}, "variant 'derived', asked 'paper'"),
        ({"likelihood": "ou"}, "likelihood 'iid', asked 'ou'"),
        ({"solver": "diffrax"}, "solver 'quadrature', asked 'diffrax'"),
        ({"sampler": "smc"}, "sampler 'nuts', asked 'smc'"),
    ],
)
def test_a_fit_made_otherwise_is_not_reused_and_the_reason_is_named(data_file, change, said):
    made = FitSettings(chains=2, warmup=600, draws=600, seed=1, progress=False)
    asked = dataclasses.replace(made, **change)
    assert reuse_mismatch(_saved_fit(made, data_file), asked) == said


def test_other_runs_or_changed_data_are_not_reused(data_file, tmp_path):
    made = FitSettings(chains=2, warmup=100, draws=100, progress=False)
    idata = _saved_fit(made, data_file)
    ids = [r.run_id for r in load(data_file).runs]
    assert "runs " in reuse_mismatch(idata, made, ids[:1], [data_file])
    other = tmp_path / "other.nc"
    save(make_synthetic(runs=RUNS, n_obs=9, seed=4), other)  # same runs, other depths
    assert reuse_mismatch(idata, made, ids, [other]) == f"its data files differ from {other}"


def test_an_unrecorded_setting_is_the_old_default_or_a_difference(data_file):
    """A fit made before the A/B switch and the solver were recorded used the clipped switch and
    diffrax (`_meta.UNRECORDED_SWITCH`): it stands for a fit asking those, not for today's
    defaults; a setting with no known old value is a difference."""
    made = FitSettings(chains=2, warmup=100, draws=100, switch="clipped", solver="diffrax", progress=False)
    old = _saved_fit(made, data_file, drop=("switch", "solver"))
    assert reuse_mismatch(old, made) is None
    today = dataclasses.replace(made, switch="soft", solver="quadrature")
    assert reuse_mismatch(old, today) == "solver 'diffrax', asked 'quadrature'; switch 'clipped', asked 'soft'"
    assert reuse_mismatch(_saved_fit(made, data_file, drop=("smc_steps",)), made) == "smc_steps not recorded (asked 25)"
    old.posterior.attrs.pop("sampler")
    assert reuse_mismatch(old, made) == "it records no sampler settings"


def test_a_fit_of_an_earlier_engine_is_stale_unless_allowed(data_file, tmp_path):
    """A fit made by an earlier fitting engine (one that records none was made by engine 1, the
    Adam-only MAP) does not stand for a fit made today: `--reuse` refuses it unless stale fits are
    allowed explicitly."""
    made = FitSettings(chains=2, warmup=100, draws=100, progress=False)
    old = _saved_fit(made, data_file)
    old.posterior.attrs.pop("fit_engine")
    why = reuse_mismatch(old, made)
    assert (
        why == f"made by fit engine 1 (Adam-only MAP), today's is {FIT_ENGINE} (the L-BFGS-polished MAP): a stale fit"
    )
    assert reuse_mismatch(old, made, allow_stale=True) is None
    path = tmp_path / "old.nc"
    old.to_netcdf(path)
    with pytest.raises(FileExistsError, match="a stale fit"):
        reusable_fit(path, made)
    assert reusable_fit(path, made, allow_stale=True) is not None


def test_a_fit_records_the_engine_that_made_it():
    prov = fit_provenance(FitSettings(progress=False), _FakeMap(), {"mass_init": "laplace", "map": 0.0, "sample": 0.0},
                          sr.Params.paper())  # fmt: skip
    assert prov["fit_engine"] == FIT_ENGINE


class _FakeMap:  # a MAP result with no values: the provenance's other fields do not read it
    values: dict = {}


def test_reusable_fit_reads_refuses_or_yields_to_force(data_file, tmp_path):
    made = FitSettings(chains=2, warmup=100, draws=100, progress=False)
    path = tmp_path / "fit.nc"
    assert reusable_fit(path, made) is None  # nothing saved: fit
    _saved_fit(made, data_file).to_netcdf(path)
    assert reusable_fit(path, made, data_files=[data_file]).posterior["C"].shape == (2, 3)
    longer = dataclasses.replace(made, draws=500)
    with pytest.raises(FileExistsError, match=r"fit\.nc was made otherwise than asked \(draws 100 < 500 asked\)"):
        reusable_fit(path, longer)
    assert reusable_fit(path, longer, force=True) is None  # refit and replace
    assert path.exists()  # nothing is removed here: the caller's write replaces it
