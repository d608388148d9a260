"""The command line keeps its compiled programs on disk (JAX's persistent compilation cache), in
the folder the user names or under ~/.cache, never over a cache the caller chose, and not at all
when turned off."""

import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from sinkrise import enable_compilation_cache
from sinkrise._compile_cache import default_cache_dir


@pytest.fixture
def no_chosen_cache():
    """As in a fresh process: no compilation cache chosen (the test session's is put back after)."""
    chosen = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", None)
    try:
        yield chosen
    finally:
        jax.config.update("jax_compilation_cache_dir", chosen)


def test_default_folder_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("SINKRISE_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "sinkrise" / "jax"
    monkeypatch.setenv("SINKRISE_CACHE_DIR", str(tmp_path / "mine"))
    assert default_cache_dir() == tmp_path / "mine"
    for off in ("off", "OFF", "0", "none"):
        monkeypatch.setenv("SINKRISE_CACHE_DIR", off)
        assert default_cache_dir() is None


def test_enable_keeps_a_chosen_cache(tmp_path):
    chosen = jax.config.jax_compilation_cache_dir  # the test session's own (conftest)
    assert chosen and enable_compilation_cache(tmp_path / "other") == Path(chosen)
    assert jax.config.jax_compilation_cache_dir == chosen


def test_enable_can_be_turned_off_and_names_its_folder(monkeypatch, tmp_path, no_chosen_cache):
    monkeypatch.setenv("SINKRISE_CACHE_DIR", "off")
    assert enable_compilation_cache() is None and jax.config.jax_compilation_cache_dir is None
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert enable_compilation_cache(blocker / "cache") is None  # cannot be made: left off
    monkeypatch.setenv("SINKRISE_CACHE_DIR", str(tmp_path / "mine"))
    assert enable_compilation_cache() == tmp_path / "mine"
    assert jax.config.jax_compilation_cache_dir == str(tmp_path / "mine")
    assert jax.config.jax_compilation_cache_max_size > 0


def test_cli_writes_its_programs_to_the_cache_and_reads_them_back(tmp_path):
    """Two `sinkrise simulate` commands with an empty cache folder: the first fills it, the
    second compiles nothing new (the folder does not grow) and prints the same result."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env |= {"SINKRISE_CACHE_DIR": str(tmp_path / "cache"), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    cmd = [sys.executable, "-c", "import sys; from sinkrise.cli import main; sys.exit(main(sys.argv[1:]))",
           "simulate", "-A", "0.1", "-f", "12", "--h0", "0.5", "--t1", "5", "--json"]  # fmt: skip
    first = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-800:]
    files = sorted(p.name for p in (tmp_path / "cache").iterdir())
    assert len(files) >= 1
    second = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=tmp_path)
    assert second.returncode == 0, second.stderr[-800:]
    assert sorted(p.name for p in (tmp_path / "cache").iterdir()) == files
    assert second.stdout == first.stdout


def test_fit_jobs_switch_the_cache_on_in_their_worker(monkeypatch, tmp_path, no_chosen_cache):
    """`run_fit_job` (what Dask workers run) turns the cache on, so that the leave-one-run-out
    fits of one shape in other processes load the programs the first one compiled (the fit itself
    is replaced here: only the switch is under test)."""
    from sinkrise import data
    from sinkrise.calibration import FitJob, FitSettings, _fit, run_fit_job
    from sinkrise.synthetic import make_synthetic

    src = str(data.save(make_synthetic(runs=[(0.1, 3.0, 0.5)], n_obs=5, seed=1), tmp_path / "s.nc"))
    seen = []
    monkeypatch.setattr(_fit, "calibrate", lambda *a, **k: seen.append(jax.config.jax_compilation_cache_dir))
    monkeypatch.setattr(_fit, "save_idata", lambda idata, out: None)
    monkeypatch.setenv("SINKRISE_CACHE_DIR", str(tmp_path / "worker-cache"))
    job = FitJob(data=src, out=str(tmp_path / "fit.nc"), settings=FitSettings(progress=False), run_ids=())
    assert run_fit_job(job) == job.out
    assert seen == [str(tmp_path / "worker-cache")]


def test_fast_compile_flags_are_set_unless_the_caller_chose_flags_and_xla_accepts_them():
    """`use_fast_compile` sets XLA_FLAGS before JAX's backend starts (a fresh process: this one
    already has the test session's), keeps a caller's flags, and XLA runs with them (it aborts
    the process on a flag it does not know, so a jaxlib that dropped one fails here)."""
    script = (
        "import os\n"
        "from sinkrise import FAST_COMPILE_FLAGS, use_fast_compile\n"
        "first = use_fast_compile()\n"
        "import sinkrise.calibration, jax.numpy as jnp\n"
        "print(first, os.environ['XLA_FLAGS'] == FAST_COMPILE_FLAGS, use_fast_compile(), float(jnp.ones(3).sum()))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["True", "True", "False", "3.0"]
    env["XLA_FLAGS"] = "--xla_cpu_parallel_codegen_split_count=1"  # the caller's choice stands
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["False", "False", "False", "3.0"]


def test_fast_compile_jit_matches_filter_jit_and_compiles_once_per_static_form():
    """`filter_jit_fast_compile` (the posterior predictive's, the log-likelihood's and the predicted
    depths' programs): arrays traced, the rest static and in the cache key, as `equinox.filter_jit`;
    the same values; XLA takes its options (it refuses an option it does not know)."""
    import equinox as eqx
    import jax.numpy as jnp
    import numpy as np

    from sinkrise._compile_cache import FAST_COMPILE_OPTIONS, _fast_options, filter_jit_fast_compile

    traces = []

    def f(x, n, scale=1.0):
        traces.append((n, scale))
        return {"s": jnp.sum(jnp.sin(x) ** n) * scale, "x": x * n}

    fast = filter_jit_fast_compile(f)
    x = jnp.linspace(0.0, 1.0, 7)
    got, ref = fast(x, 2), eqx.filter_jit(f)(x, 2)
    np.testing.assert_allclose(got["s"], ref["s"], rtol=1e-14)
    np.testing.assert_array_equal(got["x"], ref["x"])
    assert fast.__name__ == "f"
    traces.clear()
    fast(x + 1.0, 2)  # new values, same shapes and statics: no new trace
    fast(np.asarray(x) * 2.0, 2)
    assert traces == []
    fast(x, 3)
    fast(x, 2, scale=2.0)
    fast(x[:3], 2)
    assert traces == [(3, 1.0), (2, 2.0), (2, 1.0)]
    np.testing.assert_allclose(fast(x, 2, scale=2.0)["s"], 2.0 * ref["s"], rtol=1e-14)
    assert _fast_options() == FAST_COMPILE_OPTIONS  # this XLA takes every option
    with pytest.raises(Exception, match="xla_no_such_option"):
        jax.jit(jnp.sin, compiler_options={"xla_no_such_option": True}).lower(x).compile()


def test_fast_compile_falls_back_to_xla_defaults_where_an_option_is_unknown(monkeypatch):
    """A later XLA that drops one of the options must not break the programs that use them."""
    import jax.numpy as jnp

    from sinkrise import _compile_cache as cc

    monkeypatch.setattr(cc, "FAST_COMPILE_OPTIONS", {"xla_no_such_option": True})
    monkeypatch.setattr(cc, "GRADIENT_COMPILE_OPTIONS", {"xla_no_such_option": True})
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    cc._accepted.cache_clear()
    try:
        assert cc._fast_options() is None and cc.gradient_compile_options() is None
        assert float(cc.filter_jit_fast_compile(lambda x: jnp.sum(x) * 2)(jnp.ones(3))) == 6.0
    finally:
        cc._accepted.cache_clear()


def test_gradient_options_unless_the_caller_chose_xla_flags(monkeypatch):
    """The fit's gradient program (`calibration.programs.potential_and_grad`) compiles with
    `GRADIENT_COMPILE_OPTIONS` (this XLA takes them), except in a process whose caller set
    `XLA_FLAGS` (this test session's fast-compile flags), whose flags then hold for it too."""
    from sinkrise import _compile_cache as cc

    monkeypatch.setenv("XLA_FLAGS", cc.FAST_COMPILE_FLAGS)
    assert cc.gradient_compile_options() is None
    monkeypatch.delenv("XLA_FLAGS")
    assert cc.gradient_compile_options() == cc.GRADIENT_COMPILE_OPTIONS
