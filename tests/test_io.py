"""Result files: atomic writes, refusing to overwrite, and strict reading back.

No solver here: a fake `Solution` with the real field layout stands in (fast, no JAX compile).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import signal
import subprocess
import sys
import types
import zipfile

import numpy as np
import pytest

from jaxadmm.app import results as io

IO_PY = pathlib.Path(io.__file__)


def fake_solution(N=5, b=3, d=3, value=0.0, status="iteration cap"):
    """An object with what `io.save` reads from a `solver.Solution`."""
    nx, nu = 2 * d, 2 * d
    h = {
        "max_violation": np.array([1.0, 0.5]),
        "cost": np.array([3.0, 2.0]),
        "penalty": np.array([1.0, 2.0]),
    }
    summary = {
        "status": status,
        "converged": status == "converged",
        "cost": float("nan"),
        "max_violation": float("inf"),
        "outer_iterations": 2,
        "model": {"dim": d},
        "load_start": [0.0] * d,
        "nested": {"x": np.float64(value), "a": np.arange(2)},
    }
    return types.SimpleNamespace(
        t=np.arange(N) * 0.25,
        load_states=np.full((N, 2 * d), value),
        load_controls=np.full((N - 1, b * d), value),
        agent_states=np.full((b, N, nx), value),
        agent_controls=np.full((b, N - 1, nu), value),
        history=h,
        iterates=None,
        summary=lambda: summary,
    )


def hidden_temps(directory: pathlib.Path):
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


def test_save_and_load_round_trip(tmp_path):
    run = tmp_path / "run"
    io.save(fake_solution(value=1.5), run, figures=False)
    arrays, summary = io.load_result(run)
    assert arrays["load_states"].shape == (5, 6) and float(arrays["load_states"][0, 0]) == 1.5
    assert arrays["penalty_history"].tolist() == [1.0, 2.0]
    assert summary["status"] == "iteration cap"
    # non-finite numbers become null: the file is strict JSON
    assert summary["cost"] is None and summary["max_violation"] is None
    assert summary["nested"] == {"x": 1.5, "a": [0, 1]}
    json.loads(
        (run / "summary.json").read_text(),
        parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"),
    )
    assert hidden_temps(run) == []


def test_refuses_existing_results_without_force(tmp_path):
    run = tmp_path / "run"
    io.save(fake_solution(value=1.0), run, figures=False)
    old = {p.name: p.read_bytes() for p in run.iterdir()}
    with pytest.raises(io.OutputExistsError, match="already holds result.npz, summary.json"):
        io.save(fake_solution(value=2.0), run, figures=False)
    assert {p.name: p.read_bytes() for p in run.iterdir()} == old
    io.save(fake_solution(value=2.0), run, force=True, figures=False)
    assert float(io.load_result(run)[0]["load_states"][0, 0]) == 2.0


def test_check_writable_creates_nothing(tmp_path, monkeypatch):
    target = tmp_path / "a" / "b" / "run"
    assert io.check_writable(target) == target
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "file").write_text("x")
    with pytest.raises(io.OutputExistsError, match="exists and is not a directory"):
        io.check_writable(tmp_path / "file")
    with pytest.raises(io.OutputExistsError, match="is not a directory"):
        io.check_writable(tmp_path / "file" / "run")
    monkeypatch.setattr(io.os, "access", lambda *a: False)
    with pytest.raises(io.OutputExistsError, match="is not writable"):
        io.check_writable(tmp_path / "new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


# --- interrupted writes -----------------------------------------------------------------------


@pytest.mark.parametrize("exc", [RuntimeError("disk on fire"), KeyboardInterrupt()])
def test_failed_npz_write_keeps_old_files(tmp_path, monkeypatch, exc):
    run = tmp_path / "run"
    io.save(fake_solution(value=1.0), run, figures=False)
    old = {p.name: p.read_bytes() for p in run.iterdir()}
    real_savez = np.savez

    def savez_then_fail(f, **arrays):
        real_savez(f, **arrays)  # a complete archive's bytes are in the temp file ...
        f.write(b"garbage")
        raise exc  # ... and then the writer dies before the rename

    monkeypatch.setattr(np, "savez", savez_then_fail)
    with pytest.raises(type(exc)):
        io.save(fake_solution(value=2.0), run, force=True, figures=False)
    assert {p.name: p.read_bytes() for p in run.iterdir()} == old  # old pair, no temp file
    assert float(io.load_result(run)[0]["load_states"][0, 0]) == 1.0


def test_failed_figure_write_keeps_old_pair(tmp_path, monkeypatch):
    """The slow part (figures) runs while the new files are only staged."""
    import jaxadmm.app.plots

    run = tmp_path / "run"
    io.save(fake_solution(value=1.0), run, figures=False)
    old = {p.name: p.read_bytes() for p in run.iterdir()}

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(jaxadmm.app.plots, "save_figures", boom)
    with pytest.raises(KeyboardInterrupt):
        io.save(fake_solution(value=2.0), run, force=True, figures=True)
    assert {p.name: p.read_bytes() for p in run.iterdir()} == old


def test_failed_rename_never_pairs_old_summary_with_new_npz(tmp_path, monkeypatch):
    run = tmp_path / "run"
    io.save(fake_solution(value=1.0), run, figures=False)
    real_commit = io._commit
    calls = []

    def commit(tmp, path):
        calls.append(path.name)
        if path.name == "summary.json":
            raise OSError("interrupted between the renames")
        real_commit(tmp, path)

    monkeypatch.setattr(io, "_commit", commit)
    with pytest.raises(OSError):
        io.save(fake_solution(value=2.0), run, force=True, figures=False)
    assert calls == ["result.npz", "summary.json"]
    assert hidden_temps(run) == []
    with pytest.raises(io.ResultFileError, match="summary.json: missing"):
        io.load_result(run)  # an incomplete run is reported, not silently mixed


def test_atomic_write_bytes_failure_leaves_old_file(tmp_path):
    path = tmp_path / "summary.json"
    io.write_json(path, {"status": "old"})
    old = path.read_bytes()

    def half(f):
        f.write(b'{"status": "ne')
        raise OSError("killed")

    with pytest.raises(OSError):
        io.atomic_write_bytes(path, half)
    assert path.read_bytes() == old and hidden_temps(tmp_path) == []


KILL_CHILD = r"""
import importlib.util, sys, time
spec = importlib.util.spec_from_file_location("jaxadmm_io_alone", sys.argv[1])
io = importlib.util.module_from_spec(spec)
spec.loader.exec_module(io)          # io.py alone: NumPy only, no JAX start-up

def write(f):
    chunk = b"\x00" * (1 << 20)
    for _ in range(int(sys.argv[3])):  # a large write ...
        f.write(chunk)
    f.flush()
    print("WRITING", flush=True)
    time.sleep(600)                    # ... killed before it can finish

io.atomic_write_bytes(sys.argv[2], write)
"""


def test_sigkill_during_large_atomic_write(tmp_path):
    run = tmp_path / "run"
    io.save(fake_solution(value=1.0), run, figures=False)
    old = (run / "result.npz").read_bytes()
    p = subprocess.Popen(
        [sys.executable, "-c", KILL_CHILD, str(IO_PY), str(run / "result.npz"), "64"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert p.stdout.readline().strip() == "WRITING"
        temps = hidden_temps(run)
        assert len(temps) == 1 and (run / temps[0]).stat().st_size >= 64 << 20
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == -signal.SIGKILL
    assert (run / "result.npz").read_bytes() == old  # the old file, whole
    arrays, _ = io.load_result(run)
    assert float(arrays["load_states"][0, 0]) == 1.0
    # the only leftover is the hidden temporary file, never something named result.npz
    leftovers = sorted(p.name for p in run.iterdir())
    assert [n for n in leftovers if n.startswith("result.npz")] == ["result.npz"]
    assert all(
        n in ("result.npz", "summary.json") or (n.startswith(".result.npz.") and n.endswith(".tmp"))
        for n in leftovers
    )
    # and a later overwrite works regardless
    io.save(fake_solution(value=3.0), run, force=True, figures=False)
    assert float(io.load_result(run)[0]["load_states"][0, 0]) == 3.0


# --- reading back: missing, truncated, foreign ---------------------------------------------------


@pytest.fixture
def good_run(tmp_path):
    run = tmp_path / "run"
    io.save(fake_solution(), run, figures=False)
    return run


def _truncate(run):
    data = (run / "result.npz").read_bytes()
    (run / "result.npz").write_bytes(data[: len(data) // 2])


def _npy(run):
    with open(run / "result.npz", "wb") as f:
        np.save(f, np.arange(3))


def _pickle(run):
    import pickle

    (run / "result.npz").write_bytes(pickle.dumps({"t": [1, 2]}))


def _object_array(run):
    arrays = dict(np.load(run / "result.npz"))
    arrays["t"] = np.array([object(), 1], dtype=object)
    np.savez(run / "result.npz", **arrays)


def _missing_array(run):
    arrays = dict(np.load(run / "result.npz"))
    del arrays["agent_states"]
    np.savez(run / "result.npz", **arrays)


def _bad_shapes(run):
    arrays = dict(np.load(run / "result.npz"))
    arrays["load_states"] = arrays["load_states"][:-1]
    np.savez(run / "result.npz", **arrays)


def _bad_ndim(run):
    arrays = dict(np.load(run / "result.npz"))
    arrays["agent_states"] = arrays["agent_states"][0]
    np.savez(run / "result.npz", **arrays)


def _string_array(run):
    arrays = dict(np.load(run / "result.npz"))
    arrays["cost_history"] = np.array(["a", "b"])
    np.savez(run / "result.npz", **arrays)


def _foreign_zip(run):
    with zipfile.ZipFile(run / "result.npz", "w") as z:
        z.writestr("readme.txt", "hello")


def _truncated_json(run):
    (run / "summary.json").write_text('{"status": "conv')


def _binary_json(run):
    (run / "summary.json").write_bytes(b"\xff\xfe\x00")


def _foreign_json(run):
    (run / "summary.json").write_text('{"hello": 1}')


def _json_list(run):
    (run / "summary.json").write_text("[1, 2]")


READ_CASES = [
    ("no-dir", lambda run: __import__("shutil").rmtree(run), "not a run directory"),
    ("no-npz", lambda run: (run / "result.npz").unlink(), "result.npz: missing"),
    ("no-summary", lambda run: (run / "summary.json").unlink(), "summary.json: missing"),
    (
        "npz-is-dir",
        lambda run: ((run / "result.npz").unlink(), (run / "result.npz").mkdir()),
        "result.npz: missing",
    ),
    ("empty-npz", lambda run: (run / "result.npz").write_bytes(b""), "not a readable"),
    ("truncated-npz", _truncate, "not a readable"),
    ("npy-not-npz", _npy, "a single array"),
    ("pickle", _pickle, "not a readable"),
    ("object-array", _object_array, "not a readable"),
    ("text-file", lambda run: (run / "result.npz").write_text("hello"), "not a readable"),
    ("foreign-zip", _foreign_zip, "missing arrays"),
    ("missing-array", _missing_array, "missing arrays agent_states"),
    ("bad-shapes", _bad_shapes, "disagree with t"),
    ("bad-ndim", _bad_ndim, "has 2 dimensions, expected 3"),
    ("string-array", _string_array, "is not numeric"),
    ("truncated-json", _truncated_json, "not valid JSON"),
    ("binary-json", _binary_json, "not valid JSON"),
    ("foreign-json", _foreign_json, "not a jaxadmm summary"),
    ("json-list", _json_list, "not a jaxadmm summary"),
]


@pytest.mark.parametrize("case", READ_CASES, ids=[c[0] for c in READ_CASES])
def test_load_result_rejects_bad_files(good_run, case, monkeypatch):
    _, damage, reason = case
    damage(good_run)
    import pickle

    monkeypatch.setattr(pickle, "loads", lambda *a, **k: pytest.fail("unpickled"))
    with pytest.raises(io.ResultFileError) as info:
        io.load_result(good_run)
    msg = str(info.value)
    assert isinstance(info.value, ValueError)
    assert reason in msg and "\n" not in msg, msg
    assert str(good_run) in msg


def test_load_result_uses_allow_pickle_false(good_run, monkeypatch):
    seen = {}
    real = np.load

    def spy(*a, **k):
        seen.update(k)
        return real(*a, **k)

    monkeypatch.setattr(np, "load", spy)
    io.load_result(good_run)
    assert seen.get("allow_pickle") is False


# --- module structure and the summary ----------------------------------------------------------


def test_plots_imports_no_jaxadmm_module():
    """results imports plots (for the figures), so plots must not import results: it is
    handed the atomic writer instead."""
    import ast

    tree = ast.parse((IO_PY.parent / "plots.py").read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    assert not [m for m in names if m.startswith("jaxadmm")], names


def test_summary_from_solution_fields(tmp_path):
    import jaxadmm
    from jaxadmm.app import solve

    config = jaxadmm.load_config(
        pathlib.Path(__file__).parents[1] / "configs" / "ral20_doorway.toml"
    )
    d, b, N = config.problem["dim"], config.problem["num_agents"], config.problem["knots"]
    s = fake_solution(N=N, b=b, d=d, value=0.5)
    fields = dict(
        method="admm",
        status="converged",
        status_code=0,
        converged=True,
        outer_iterations=2,
        cost=float("nan"),
        max_violation=1e-5,
        max_cable_length_error_m=0.0,
        solve_time_s=1.0,
        compile_time_s=2.0,
        config=config,
    )
    keep = ("t", "load_states", "history")
    shaped = dict(  # 3 quadrotors with tension cables: 13 states, 4 rotors + 1 tension
        load_controls=np.full((N - 1, b), 0.5),
        agent_states=np.full((b, N, 13), 0.5),
        agent_controls=np.full((b, N - 1, 5), 0.5),
    )
    sol = solve.Solution(**fields, **shaped, **{k: getattr(s, k) for k in keep})
    out = io.summary(sol)
    assert list(out) == [
        "status",
        "converged",
        "stop_tests",
        "presolve",
        "inner_stops",
        "optimality",
        "method",
        "coordination",
        "coordination_fallback",
        "inner_caps",
        "newton_penalty_ratio",
        "first_knot_penalty_ratio",
        "distance_penalty_ratio",
        "goal_penalty_ratio",
        "agent_start",
        "retry",
        "outer_iterations",
        "solve_time_s",
        "compile_time_s",
        "cost",
        "max_violation",
        "max_cable_length_error_m",
        "load_start",
        "load_goal",
        "model",
        "cables",
        "config",
        "overlays",
        "obstacles",
        "limits",
    ]
    assert out["load_start"] == [0.5] * d and out["config"] == config.name
    assert out["overlays"] == []
    # the doorway has position copies: plain ADMM, the automatic inexact inner solves
    assert out["coordination"] == "none" and out["inner_caps"] == [5, 100]
    assert out["first_knot_penalty_ratio"] == 1.0  # the tension model: uniform penalties
    assert out["newton_penalty_ratio"] == 0.03  # the tension model's automatic Newton rows
    joint = io.summary(dataclasses.replace(sol, method="joint"))
    assert out["agent_start"] == "rollout"  # the tension model's automatic start
    assert joint["inner_caps"] is None and joint["first_knot_penalty_ratio"] is None
    assert joint["newton_penalty_ratio"] is None
    assert out["distance_penalty_ratio"] == 1.0  # the tension model: uniform distance rows
    assert joint["distance_penalty_ratio"] is None
    assert out["goal_penalty_ratio"] == 1.0  # the tension model: uniform goal rows
    assert joint["goal_penalty_ratio"] is None
    assert joint["agent_start"] is None
    assert out["retry"] is None  # one solve
    assert (out["model"]["num_agents"], out["model"]["N"]) == (b, N)
    assert len(out["obstacles"]) == len(config.obstacles["vertical"] or []) + len(
        config.obstacles["horizontal"] or []
    )
    assert all(v is not None and v is not False for v in out["limits"].values())
    io.save(sol, tmp_path / "run", figures=False)
    assert io.load_result(tmp_path / "run")[1] == json.loads(io._json_bytes(out))


def test_format_layouts_match_the_models():
    """The result format's state layouts (which the viewer reads) are the models' own."""
    import jax.numpy as jnp

    from jaxadmm.models import Quadrotor, double_integrator
    from jaxadmm.models.body_problem import BodyProblem

    quad = Quadrotor()
    assert io.agent_state_width("quadrotor", 3) == io.QUADROTOR_STATE_WIDTH == quad.nx
    q0 = BodyProblem(quad, "rk3", True).quaternion_start
    assert io.QUATERNION == slice(q0, q0 + 4)
    x = jnp.arange(1.0, quad.nx + 1.0)
    np.testing.assert_allclose(  # normalize touches exactly the quaternion block
        np.delete(np.asarray(quad.normalize(x)), np.r_[io.QUATERNION]),
        np.delete(np.asarray(x), np.r_[io.QUATERNION]),
    )
    for d in (2, 3):
        assert io.agent_state_width("double_integrator", d) == double_integrator(d, "force").nx
