"""DEM campaigns on an engine (`sinkrise.dem.engine`): run locks, the one-line errors of a bad
engine, `sinkrise dem status`, and a campaign on a Dask LocalCluster that survives a killed worker
with every run identical to a serial campaign of the same seed and chunking."""

import io
import json
import os
import shutil
import signal
import threading
import time

import numpy as np
import pytest

from sinkrise.cli import main
from sinkrise.dem import campaign, engine

HAVE_LIGGGHTS = shutil.which("liggghts") is not None


def test_run_lock_refuses_a_live_holder_and_takes_over_a_dead_one(tmp_path):
    with engine.RunLock(tmp_path, "r1") as lock:
        info = json.loads(lock.path.read_text())
        assert info["pid"] == os.getpid()
        with pytest.raises(engine.RunLocked, match=r"run r1 is being run by .* pid \d+ \(lock .*r1.lock"):
            engine.RunLock(tmp_path, "r1").acquire()
        before = info["heartbeat"]
        time.sleep(0.01)
        lock.beat()
        assert json.loads(lock.path.read_text())["heartbeat"] > before
    assert not (tmp_path / "r1.lock").exists()
    # a lock left by a process that is gone (a killed worker) is taken over
    dead = {"host": __import__("socket").gethostname(), "pid": 2**22 + 12345, "started": 0, "heartbeat": time.time()}
    (tmp_path / "r2.lock").write_text(json.dumps(dead))
    with engine.RunLock(tmp_path, "r2") as lock:
        assert json.loads(lock.path.read_text())["pid"] == os.getpid()
    # another host's lock is stale only after its heartbeat stops
    other = dict(dead, host="elsewhere", heartbeat=time.time())
    (tmp_path / "r3.lock").write_text(json.dumps(other))
    with pytest.raises(engine.RunLocked):
        engine.RunLock(tmp_path, "r3").acquire()
    (tmp_path / "r3.lock").write_text(json.dumps(dict(other, heartbeat=time.time() - 7 * 3600)))
    engine.RunLock(tmp_path, "r3").acquire().release()


@pytest.mark.parametrize(
    "extra,needle",
    [
        (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler at tcp://127.0.0.1:9"),
        (["--cluster", "lsf"], "`--cluster` must be one of slurm, pbs; got 'lsf'"),
        (["--cluster", "slurm"], "`--cluster slurm` needs `--cluster-config FILE`"),
        (["--cluster", "slurm", "--cluster-config", "nope.toml"], "cluster config nope.toml: file not found"),
    ],
)
def test_bad_engine_is_a_one_line_error_and_writes_nothing(tmp_path, capsys, extra, needle):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"preset": "smoke", "duration": 0.1, "runs": [{"A": 0.03, "f": 5}]}))
    args = ["dem", "campaign", str(spec), "--workdir", str(tmp_path / "w"), "--records", str(tmp_path / "rec")]
    assert main(args + extra) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]
    assert not (tmp_path / "rec").exists() and not (tmp_path / "w").exists()


def test_status_lists_done_running_failed_and_pending(tmp_path, capsys):
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"preset": "smoke", "runs": [{"A": 0.03, "f": f} for f in (5, 6, 7, 8)]}))
    rec = tmp_path / "rec"
    rec.mkdir()
    (rec / "smoke-A0.030-f5.json").write_text("{}")
    (rec / "smoke-A0.030-f6.failed").write_text("RuntimeError: LIGGGHTS stopped\n")
    lock = engine.RunLock(rec, "smoke-A0.030-f7").acquire()
    try:
        assert main(["dem", "status", str(rec), "--spec", str(spec), "--json"]) == 0
        st = json.loads(capsys.readouterr().out)
        assert st["done"] == ["smoke-A0.030-f5"] and st["pending"] == ["smoke-A0.030-f8"]
        assert st["failed"] == [["smoke-A0.030-f6", "RuntimeError: LIGGGHTS stopped"]]
        assert st["running"][0][0] == "smoke-A0.030-f7" and st["running"][0][1]["stale"] is False
        assert main(["dem", "status", str(rec)]) == 0
        out = capsys.readouterr().out
        assert "failed: smoke-A0.030-f6: RuntimeError" in out and "running: smoke-A0.030-f7" in out
    finally:
        lock.release()


@pytest.mark.skipif(not HAVE_LIGGGHTS, reason="LIGGGHTS not installed (.ci/run installs it)")
def test_campaign_on_a_local_cluster_survives_a_killed_worker(tmp_path):
    """Two smoke runs in 0.05 s chunks on a 2-worker LocalCluster; the worker of one run is killed
    (SIGKILL) after its first chunk. The task is resubmitted, continues from its last chunk, and
    both runs' records equal those of a serial campaign of the same seed and chunking, bit for bit
    (LIGGGHTS restarts are exact); the records name the worker that made them."""
    from distributed import Client, LocalCluster

    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"preset": "smoke", "duration": 0.2, "chunk_time": 0.05,
                                "runs": [{"A": 0.03, "f": 5}, {"A": 0.03, "f": 8}]}))  # fmt: skip
    serial = tmp_path / "serial"
    ids = campaign.run_campaign(spec, serial, cores=1, records=serial / "rec", log=io.StringIO())
    assert ids == ["smoke-A0.030-f5", "smoke-A0.030-f8"]
    work = tmp_path / "dask"
    work.mkdir()
    shutil.copytree(serial / "bed", work / "bed")  # the same settled bed (re-settling is deterministic too)
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(cluster)
    killed = {}
    try:
        result = {}

        def go():
            result["ids"] = campaign.run_campaign(spec, work, records=work / "rec", client=client,
                                                  log=io.StringIO())  # fmt: skip

        thread = threading.Thread(target=go)
        thread.start()
        state = work / "runs" / "smoke-A0.030-f8" / "state.json"
        deadline = time.time() + 300
        while time.time() < deadline and not killed:
            if state.exists() and len(json.loads(state.read_text())["chunks"]) >= 1:
                where = {k: w for w, keys in client.processing().items() for k in keys}
                addr = where.get("dem-smoke-A0.030-f8")
                if addr is not None:
                    pid = client.run(os.getpid, workers=[addr])[addr]
                    killed["chunks"] = len(json.loads(state.read_text())["chunks"])
                    os.kill(pid, signal.SIGKILL)
                    killed["pid"] = pid
            time.sleep(0.05)
        thread.join(timeout=600)
        assert killed, "the run finished before its worker could be killed"
        assert result["ids"] == ids
    finally:
        client.close()
        cluster.close()
    chunks = json.loads(state.read_text())["chunks"]
    assert len(chunks) == 4 and killed["chunks"] < 4  # it continued: 4 chunks in all, none redone
    for rid in ids:
        a = np.load(serial / "rec" / f"{rid}.npz")
        b = np.load(work / "rec" / f"{rid}.npz")
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=f"{rid}: {k}")
        meta = json.loads((work / "rec" / f"{rid}.json").read_text())
        assert meta["made_by"]["worker"] != "serial" and meta["made_by"]["host"]
        assert not (work / "rec" / f"{rid}.lock").exists()


@pytest.mark.slow
def test_fit_fan_out_on_a_local_cluster_equals_serial_fits(tmp_path):
    """Two fits (different seeds) as picklable jobs: on a 2-worker LocalCluster they give the
    same posteriors as the same jobs run serially, bit for bit (same code, seeds and float64 on
    the same CPU); a finished job's output is not redone. Slow (280 s on the 2-core machine when
    every worker process compiled the fit's programs again; they now share the test session's
    compilation cache, not re-measured): `python -m pytest -m slow`."""
    import arviz as az
    from distributed import Client, LocalCluster

    from sinkrise import data
    from sinkrise.calibration import FitJob, FitSettings, run_fit_job
    from sinkrise.engine import fan_out
    from sinkrise.synthetic import make_synthetic

    src = str(data.save(make_synthetic(runs=[(0.1, 3.0, 0.5), (0.1, 12.0, 0.5)], n_obs=9, seed=1), tmp_path / "s.nc"))

    def jobs(folder):
        return [FitJob(data=src, out=str(tmp_path / folder / f"fit{s}.nc"), run_ids=(),
                       settings=FitSettings(chains=1, warmup=15, draws=15, seed=s, map_starts=2, map_steps=20,
                                            progress=False, solver="quadrature"))
                for s in (0, 1)]  # fmt: skip

    for folder in ("serial", "dask"):
        (tmp_path / folder).mkdir()
    seen = {"serial": [], "dask": []}  # on_done: each job's index and output, its file already written

    def done(folder):
        return lambda i, out: seen[folder].append((i, out, os.path.exists(out)))

    serial = fan_out(run_fit_job, jobs("serial"), None, progress=False, on_done=done("serial"))
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(cluster)
    try:
        distributed = fan_out(run_fit_job, jobs("dask"), client, progress=False, on_done=done("dask"))
    finally:
        client.close()
        cluster.close()
    assert [p.replace("serial", "dask") for p in serial] == distributed
    assert seen["serial"] == [(i, p, True) for i, p in enumerate(serial)]
    assert sorted(seen["dask"]) == [(i, p, True) for i, p in enumerate(distributed)]
    for a, b in zip(serial, distributed):
        pa, pb = az.from_netcdf(a).posterior, az.from_netcdf(b).posterior
        for k in ("C", "v_inf", "C_sink", "beta", "sigma_model"):
            np.testing.assert_array_equal(pa[k].values, pb[k].values, err_msg=k)
    before = os.path.getmtime(serial[0])
    assert fan_out(run_fit_job, jobs("serial")[:1], None, progress=False) == serial[:1]
    assert os.path.getmtime(serial[0]) == before  # not redone


def test_slurm_config_makes_the_documented_job_script(tmp_path):
    """The docs' SLURM config (jobs = 0 here, so nothing is submitted): 16 cores per job, 4 MPI
    ranks per run -> 4 single-threaded worker processes per job, the partition, memory, walltime,
    prologue and extra directives in the script."""
    from sinkrise.engine import _cluster_from_config

    cfg = tmp_path / "slurm.toml"
    cfg.write_text('queue = "compute"\ncores = 16\nmemory = "32GB"\nwalltime = "24:00:00"\njobs = 0\n'
                   'ranks_per_run = 4\nprologue = ["module load openmpi"]\nextra = ["--account=granular"]\n')  # fmt: skip
    cluster = _cluster_from_config("slurm", cfg)
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    for needle in ("#SBATCH -p compute", "#SBATCH --cpus-per-task=16", "#SBATCH -t 24:00:00", "--account=granular",
                   "module load openmpi", "--nthreads 1", "--nworkers 4"):  # fmt: skip
        assert needle in script, (needle, script)
    cfg.write_text(cfg.read_text().replace("ranks_per_run = 4", "ranks_per_run = 32"))
    with pytest.raises(engine.EngineError, match=r"`ranks_per_run` must be in \[1, cores = 16\], got 32"):
        _cluster_from_config("slurm", cfg)


def test_fan_out_calls_on_done_as_each_serial_task_ends():
    """`fan_out(..., on_done=)` (what predict_dem archives each fit with): called once per item,
    with its index and result, before the next item starts."""
    from sinkrise.engine import fan_out

    log = []
    out = fan_out(lambda x: log.append(("run", x)) or x * x, [1, 2, 3], None, progress=False,
                  on_done=lambda i, r: log.append(("done", i, r)))  # fmt: skip
    assert out == [1, 4, 9]
    assert log == [("run", 1), ("done", 0, 1), ("run", 2), ("done", 1, 4), ("run", 3), ("done", 2, 9)]
