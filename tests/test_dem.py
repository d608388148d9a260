"""The LIGGGHTS pipeline: deck templates, parsers on committed fixture output, error paths and a
tiny end-to-end smoke run through driver, parser and data format."""

import json
import math
import shutil

import numpy as np
import pytest

from sinkrise import dem
from sinkrise.dem import decks, parse, runner

FIXTURES = __import__("pathlib").Path(__file__).parent / "fixtures" / "dem"
HAVE_LIGGGHTS = shutil.which("liggghts") is not None


def test_presets_and_overrides():
    lab = dem.preset("lab")
    assert (lab.box_x, lab.box_y, lab.bed_depth, lab.ao_radius, lab.h0) == (0.8, 0.25, 0.6, 0.06, 0.3)
    assert 15000 < lab.grains < 22000 and lab.output_rate == pytest.approx(1000.0)
    assert dem.preset("paper").grains == 82340
    assert dem.preset("lab", friction=0.3).friction == 0.3
    with pytest.raises(ValueError, match="unknown DEM preset"):
        dem.preset("huge")
    with pytest.raises(ValueError, match="`h0` must lie in"):
        dem.preset("lab", h0=0.59)
    with pytest.raises(ValueError, match="`friction`"):
        dem.preset("lab", friction=-1.0)


def test_decks_render_completely():
    cfg = dem.preset("lab")
    s = decks.settle_deck(cfg, "bed.restart", "bed.dump", processors=1)
    o = decks.oscillate_deck(cfg, 0.1, 4.0, "bed.restart", "c0.restart", "ao0.txt", 10100, 10000, 1, processors=2)
    for deck in (s, o):
        assert "$" not in deck.replace("${", "")  # only LIGGGHTS variables remain
        assert "neighbor        0.015 bin" in deck and "multi" not in deck.split("#")[0]
        assert "pair_style      gran model hertz tangential history" in deck
    assert "compress no" in s and "boundary        p p f" in s
    assert "processors      2 1 1" in o
    assert "fix osc ao move variable v_dx NULL NULL v_vx NULL NULL" in o
    # the AO is not in the integrating group
    assert "fix integr grains nve/sphere" in o and "group           grains subtract all ao" in o
    # fix move restores its origin from the restart file: dx is absolute in every chunk
    assert f"variable dx equal 0.1*sin({2 * math.pi * 4.0!r}*v_t)" in o
    assert decks.liggghts_seeds(1) == decks.liggghts_seeds(1) and len(set(decks.liggghts_seeds(1))) == 3
    assert all(p > 10000 for p in decks.liggghts_seeds(7))


def test_parse_ao_fixture_drops_truncated_last_line():
    ao = parse.read_ao_file(FIXTURES / "ao_chunk.txt")
    assert set(ao) == set(parse.AO_COLUMNS)
    assert len(ao["t"]) == 100 and np.all(np.diff(ao["t"]) > 0)
    np.testing.assert_allclose(ao["t"][:2], [0.001, 0.002])


def test_parse_ao_rejects_malformed(tmp_path):
    bad = tmp_path / "ao.txt"
    bad.write_text("# t x y z vx vy vz fx fy fz\n0 1 2 3 4 5 6 7 8 9\n0 1 2 x 4 5 6 7 8 9\n0 1 2 3 4 5 6 7 8 9\n")
    with pytest.raises(ValueError, match=r"ao.txt: line 3: non-numeric"):
        parse.read_ao_file(bad)


def test_log_error_and_tail():
    assert parse.log_error(FIXTURES / "chunk.log") is None
    assert "Loop time" in parse.log_tail(FIXTURES / "chunk.log", 40)


def test_measure_surface_of_synthetic_bed(rng):
    r, area = 0.01, 0.2 * 0.2
    n = 2000  # packing 0.6 up to z = 0.4 would need n = 0.6 * area * 0.4 / v
    v = 4 / 3 * np.pi * r**3
    top = n * v / (0.6 * area)
    z = rng.uniform(r, top, n)
    z = np.concatenate([z, [top + 0.05]])  # one loose grain on top
    surface = parse.measure_surface(z, np.full(z.size, r), area)
    assert abs(surface - top) < 2 * r


def test_missing_liggghts_says_how_to_install():
    with pytest.raises(runner.LiggghtsNotFoundError, match="apt-get install -y liggghts"):
        runner.find_liggghts("no-such-liggghts-binary")


@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="LIGGGHTS not installed (.ci/run installs it)")
def test_failed_run_shows_log_tail_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(decks, "settle_deck", lambda *a, **k: "units si\nthis_is_not_a_command 1 2\n")
    with pytest.raises(runner.DEMRunError, match="(?s)ERROR.*log tail"):
        runner.settle(dem.preset("smoke"), tmp_path / "bed")
    assert not (tmp_path / "bed" / "bed.json").exists()


def test_failed_run_with_undecodable_output_is_still_a_clear_error(tmp_path):
    # LIGGGHTS 3.8.0 on CI printed stray non-UTF-8 bytes after its ERROR line; a stand-in
    # executable does the same, so this runs whether or not LIGGGHTS is installed.
    fake = tmp_path / "fake-liggghts"
    fake.write_text(
        "#!/bin/sh\n"
        "for a; do case $prev in -log) log=$a;; esac; prev=$a; done\n"
        "printf 'ERROR: Unknown command: bogus (./src/input.cpp:259)\\n' > \"$log\"\n"
        "printf 'ERROR: Unknown command\\nE\\376\\341\\\\\\005\\n'\n"
        "exit 1\n"
    )
    fake.chmod(0o755)
    with pytest.raises(runner.DEMRunError, match="(?s)Unknown command.*log tail"):
        runner.settle(dem.preset("smoke"), tmp_path / "bed", executable=str(fake))
    assert not (tmp_path / "bed" / "bed.json").exists()


def test_version_query_writes_nothing_into_the_working_directory(tmp_path, monkeypatch):
    # LIGGGHTS writes log.liggghts into its working directory even for `-h` (a stray one was once
    # committed at the repository root); a stand-in executable does the same
    fake = tmp_path / "fake-liggghts"
    fake.write_text("#!/bin/sh\necho 'LIGGGHTS (Version LIGGGHTS-PUBLIC 3.8.0, compiled today)' | tee log.liggghts\n")
    fake.chmod(0o755)
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    assert runner.liggghts_version(str(fake)) == "LIGGGHTS-PUBLIC 3.8.0"
    assert list(work.iterdir()) == []


@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="LIGGGHTS not installed (.ci/run installs it)")
def test_smoke_run_end_to_end(tmp_path):
    cfg = dem.preset("smoke")
    bed = runner.settle(cfg, tmp_path / "bed")
    assert 0.05 < bed.h0 < 0.15 and bed.n_grains > 300
    assert bed.liggghts_version.startswith("LIGGGHTS")
    assert not (tmp_path / "bed" / "bed.dump").exists()
    seen = []
    # 0.05 s chunks at 5 Hz end mid-stroke (x = A), so a wrong origin after the restart would show
    res = runner.run(
        cfg, 0.03, 5.0, 0.1, tmp_path / "run", bed=bed, chunk_time=0.05, progress=lambda t, T: seen.append(t)
    )
    assert res.end == "duration" and seen == pytest.approx([0.05, 0.1])
    t = res.series["t"]
    assert t.size == 100 and np.all(np.diff(t) > 0) and 1 / np.median(np.diff(t)) == pytest.approx(1000.0)
    # the prescribed oscillation is followed across the restart chunk
    np.testing.assert_allclose(res.series["x"], 0.03 * np.sin(2 * np.pi * 5.0 * t), atol=1e-6)
    np.testing.assert_allclose(res.series["depth"], bed.surface - res.series["z"])
    assert res.meta["liggghts_version"] == bed.liggghts_version and len(res.meta["deck_hash"]) == 64
    state = json.loads((tmp_path / "run" / "state.json").read_text())
    assert len(state["chunks"]) == 2 and state["end"] == "duration"
    # resuming a finished run does not run LIGGGHTS again
    again = runner.run(cfg, 0.03, 5.0, 0.1, tmp_path / "run", bed=bed, chunk_time=0.05, executable="liggghts")
    np.testing.assert_array_equal(again.series["t"], t)


def test_resistance_analysis_recovers_C_and_vc():
    """A synthetic force series built from Eq. ResForce with known C and v_c is analysed back."""
    import sinkrise as sr
    from sinkrise.dem.analysis import fit_C, stroke_table, vc_estimates

    C, vc = 1500.0, 2.0
    p = sr.Params.paper(C=C, vc=sr.ConstantVc(v=vc))
    tables = []
    for A, f in [(0.1, 2.0), (0.1, 6.0)]:  # A w = 1.26 (case A) and 3.77 m/s (case B)
        w = 2 * np.pi * f
        t = np.arange(0, 3.0, 1e-3)
        depth = 0.3 - 0.02 * t
        phase = (w * t + np.pi / 2) % np.pi - np.pi / 2  # phase within the current stroke
        F = np.asarray(sr.resistance_force(phase / w, depth, A, w, p))
        rng = np.random.default_rng(0)
        series = {"t": t, "fx": F * (1 + 0.01 * rng.standard_normal(t.size)), "depth": depth}
        tables.append(stroke_table(series, A, f))
    C_hat, se = fit_C(tables)
    assert abs(C_hat - C) < 0.05 * C and se < 0.05 * C
    assert tables[0]["censored"].all()  # A w < v_c: the force grows through the whole stroke
    _, med, n = vc_estimates(tables[1:])
    assert n.sum() > 10
    np.testing.assert_allclose(np.nanmedian(med), vc, rtol=0.1)


@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="LIGGGHTS not installed (.ci/run installs it)")
def test_dem_run_cli_writes_the_data_format(tmp_path, capsys):
    from sinkrise import data
    from sinkrise.cli import main

    out = tmp_path / "run.nc"
    args = ["dem", "run", "--preset", "smoke", "-A", "0.03", "-f", "5", "--duration", "0.1", "--chunk", "0.1",
            "--workdir", str(tmp_path / "w"), "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    ts = data.load(out)
    run = ts.runs[0]
    assert run.source == "dem" and run.A == 0.03 and run.f == 5.0 and run.t[-1] > 0.05
    assert json.loads(run.provenance)["liggghts_version"].startswith("LIGGGHTS")
    assert main(args) == 2  # the result file is not overwritten
    assert main(["dem", "run", "--preset", "smoke", "-A", "-1", "-f", "5", "--workdir", str(tmp_path / "w")]) == 2


def test_finished_campaign_does_not_settle_a_bed_again(tmp_path, monkeypatch):
    from sinkrise.dem import campaign

    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"preset": "smoke", "duration": 0.1, "runs": [{"A": 0.03, "f": 5}]}))
    records = tmp_path / "records"
    records.mkdir()
    rid = campaign.run_id(dem.preset("smoke"), 0.03, 5)
    (records / f"{rid}.json").write_text("{}")

    def no_settle(*a, **k):
        raise AssertionError("settled a bed for a finished campaign")

    monkeypatch.setattr(runner, "settle", no_settle)
    log = __import__("io").StringIO()
    assert campaign.run_campaign(spec, tmp_path / "work", cores=1, log=log, records=records) == [rid]
    assert "1/1 runs done, 0 to go" in log.getvalue() and not (tmp_path / "work").exists()
