"""The start-up caches: a traced program stored by `cache.compiled` is found again by a later
process with the same key, gives the same results as tracing, and a changed key, a damaged
entry or a disabled cache falls back to tracing."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import CONFIGS, ROOT

from jaxadmm.app import cache


def program(x, y, scale=2.0, *, power=2):
    return {"sum": jnp.sum(x**power) * scale + y, "grad": jax.grad(lambda v: jnp.sum(v**power))(x)}


@pytest.fixture
def cache_on(tmp_path, monkeypatch):
    """The exported cache on under tmp_path, without touching JAX's global XLA-cache setting."""
    monkeypatch.setenv("JAXADMM_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("JAXADMM_NO_CACHE", raising=False)
    monkeypatch.setattr(cache, "_enabled", True)
    return tmp_path


def entries(root):
    return sorted((root / "exported").glob("*.bin")) if (root / "exported").exists() else []


def test_stored_then_found_with_equal_results(cache_on):
    x, y = jnp.arange(4.0), 1.5
    ref = jax.jit(program, static_argnames="power")(x, y, power=3)
    first = cache.compiled("program", program, (x, y), {"power": 3})
    assert not first.cache_hit and len(entries(cache_on)) == 1
    second = cache.compiled("program", program, (x, y), {"power": 3})
    assert second.cache_hit
    for c in (first, second):
        out = c(x, y)
        assert set(out) == {"sum", "grad"}
        np.testing.assert_array_equal(out["sum"], ref["sum"])
        np.testing.assert_array_equal(out["grad"], ref["grad"])
    # other numbers: the same program
    np.testing.assert_array_equal(second(x + 1, 0.0)["grad"], 3 * (x + 1) ** 2)


@pytest.mark.parametrize(
    "change",
    ["static", "shape", "dtype", "name", "source"],
)
def test_a_changed_key_traces_again(cache_on, monkeypatch, change):
    x, y, static, name = jnp.arange(4.0), 1.5, {"power": 2}, "program"
    cache.compiled(name, program, (x, y), static)
    if change == "static":
        static = {"power": 3}
    elif change == "shape":
        x = jnp.arange(5.0)
    elif change == "dtype":
        x = jnp.arange(4, dtype=jnp.float32)
    elif change == "name":
        name = "other"
    else:
        monkeypatch.setattr(cache, "_SOURCE_DIGEST", "edited source")
    again = cache.compiled(name, program, (x, y), static)
    assert not again.cache_hit and len(entries(cache_on)) == 2


def test_damaged_entry_falls_back(cache_on):
    x, y = jnp.arange(4.0), 1.5
    cache.compiled("program", program, (x, y))
    (entry,) = entries(cache_on)
    entry.write_bytes(b"not a pickle")
    again = cache.compiled("program", program, (x, y))
    assert not again.cache_hit
    np.testing.assert_array_equal(again(x, y)["grad"], 2 * x)
    assert cache.compiled("program", program, (x, y)).cache_hit  # rewritten


def test_off_without_the_cli_or_with_no_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXADMM_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(cache, "_enabled", False)  # the Python API: no files written
    assert not cache.compiled("program", program, (jnp.ones(2), 0.0)).cache_hit
    monkeypatch.setattr(cache, "_enabled", True)
    monkeypatch.setenv("JAXADMM_NO_CACHE", "1")
    assert not cache.compiled("program", program, (jnp.ones(2), 0.0)).cache_hit
    assert entries(tmp_path) == []


def test_cli_second_run_uses_the_cache_and_writes_the_same_result(tmp_path):
    """Two `jaxadmm solve` processes with one cache directory: the second finds the traced
    program and writes the same arrays."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAXADMM_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("JAXADMM_NO_CACHE", None)
    sets = ["--set", "problem.knots=5", "--set", "solver.max_outer_iterations=3"]
    outs = []
    for run in ("a", "b"):
        cmd = [sys.executable, "-m", "jaxadmm", "solve", str(CONFIGS / "r19_3di_3d.toml")]
        proc = subprocess.run(
            cmd + ["--out", str(tmp_path / run), "--quiet", *sets],
            env=env,
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=600,
        )
        assert proc.returncode in (0, 1), proc.stderr[-3000:]
        outs.append(tmp_path / run)
        if run == "a":  # the solver's program and the certificate's (`solve.certificate`)
            assert len(entries(tmp_path / "cache")) == 2
    with np.load(outs[0] / "result.npz") as a, np.load(outs[1] / "result.npz") as b:
        assert set(a.files) == set(b.files)
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    sa, sb = (json.loads((o / "summary.json").read_text()) for o in outs)
    assert sa["cost"] == sb["cost"] and sa["status"] == sb["status"]
    assert sa["optimality"] == {**sb["optimality"], "compile_s": sa["optimality"]["compile_s"]}
    assert len(entries(tmp_path / "cache")) == 2  # found, not stored again


def test_the_test_session_shares_one_compilation_cache():
    """tests/conftest.py points every process of the session (the pytest-xdist controller and
    its workers) at one persistent compilation cache: the directory in the environment the
    workers inherit. A test that ran the CLI in this process before (`cli.main` turns the
    application's cache on, `cache.enable_compilation_cache`) has moved JAX to the
    application's cache directory since; the order of the tests in a worker decides which."""
    path = os.environ.get("JAXADMM_TEST_XLA_CACHE")
    if cache._enabled:  # an in-process CLI run: the application's own cache
        assert jax.config.jax_compilation_cache_dir == str(cache.cache_root() / "xla")
    elif path == "off":
        assert jax.config.jax_compilation_cache_dir in (None, "")
    else:
        assert path and jax.config.jax_compilation_cache_dir == path
    if path != "off":
        assert path and os.path.isdir(path)
