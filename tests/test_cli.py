"""The command line (issue 7): bad input -> exit 2, exactly one stderr line, no traceback,
nothing written; a solve exits 0 only when converged, 1 otherwise, and saves its status.

The real solves share one small problem shape (3-D double integrators, 5 knots, one outer
iteration) so the whole file compiles the solver once.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import pytest
from test_config import BAD_INPUTS, DI3, CompileWatch, write_case

from jaxadmm.app import cli
from jaxadmm.app import results as io
from jaxadmm.app import solve as solve_module
from jaxadmm.app.config import ConfigError, load_config

SMALL = ["--set", "problem.knots=5", "--set", "solver.max_outer_iterations=1"]
# tolerances one outer iteration meets (primal ~19, dual ~42 on this problem)
LOOSE = ["--set", "solver.constraint_tolerance=1e3", "--set", "solver.dual_tolerance=1e6"]


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """An empty current directory (the default output is runs/<name>/ under it)."""
    wd = tmp_path / "wd"
    wd.mkdir()
    monkeypatch.chdir(wd)
    monkeypatch.setenv("JAXADMM_NO_CACHE", "1")
    return wd


def listing(root: pathlib.Path) -> set:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def run_cli(capsys, argv):
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_error_line(err: str, expected: str | None = None):
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("jaxadmm: error: ") or lines[0].startswith("jaxadmm view: error: ")
    assert "Traceback" not in err
    if expected is not None:
        assert lines[0] == f"jaxadmm: error: {expected}"


@pytest.fixture
def no_solve(monkeypatch):
    """Fail the test if the CLI gets as far as solving."""

    def forbidden(*a, **k):
        raise AssertionError("bad input reached the solver")

    monkeypatch.setattr(solve_module, "solve", forbidden)


@pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_exit_2_one_line_nothing_written(tmp_path, workdir, capsys, no_solve, case):
    _, base, edit, overrides, field, reason = case
    cfg = write_case(tmp_path, base, edit)
    with pytest.raises(ConfigError) as info:  # the Python API: the same message
        load_config(cfg, overrides)
    before = listing(tmp_path)
    sets = [a for o in overrides for a in ("--set", o)]
    with CompileWatch() as w:
        rc, out, err = run_cli(capsys, ["solve", str(cfg), *sets])
        rc_out, _, err_out = run_cli(
            capsys, ["solve", str(cfg), "--out", str(tmp_path / "run"), *sets]
        )
    assert rc == 2 and rc_out == 2
    assert out == ""
    assert_one_error_line(err, str(info.value))
    assert_one_error_line(err_out, str(info.value))
    assert listing(tmp_path) == before  # no runs/, no --out directory, no cache directory
    assert w.events == []  # failed before compiling anything


def test_missing_config_file(workdir, capsys, no_solve):
    rc, out, err = run_cli(capsys, ["solve", "nowhere.toml"])
    assert rc == 2 and out == ""
    assert_one_error_line(err, "nowhere.toml: file not found")
    assert listing(workdir) == set()


@pytest.mark.parametrize(
    "argv", [["solve", "--bogus"], ["solve", "--method", "newton"], ["frobnicate"], [], ["view"]]
)
def test_usage_errors(workdir, capsys, no_solve, argv):
    rc, out, err = run_cli(capsys, argv)
    assert rc == 2
    assert_one_error_line(err)
    assert listing(workdir) == set()


def test_help_exits_0(capsys):
    rc, out, _ = run_cli(capsys, ["solve", "--help"])
    assert rc == 0 and "--force" in out


def test_out_is_a_file_or_below_one(workdir, capsys, no_solve):
    (workdir / "afile").write_text("x")
    for target in ("afile", "afile/run"):
        rc, _, err = run_cli(capsys, ["solve", str(DI3), "--out", target, *SMALL])
        assert rc == 2
        assert_one_error_line(err)
        assert "afile" in err
    assert listing(workdir) == {"afile"}


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root may write anywhere")
def test_unwritable_out(workdir, capsys, no_solve):
    ro = workdir / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        rc, _, err = run_cli(capsys, ["solve", str(DI3), "--out", "ro/run", *SMALL])
    finally:
        ro.chmod(0o700)
    assert rc == 2
    assert_one_error_line(err)
    assert listing(workdir) == {"ro"}


def test_existing_results_need_force(workdir, capsys, no_solve):
    run = workdir / "runs" / "r19_3di_3d"
    run.mkdir(parents=True)
    (run / "result.npz").write_bytes(b"old npz")
    (run / "summary.json").write_text("{}")
    before = {p: p.read_bytes() for p in run.iterdir()}
    rc, out, err = run_cli(capsys, ["solve", str(DI3), *SMALL])
    assert rc == 2 and out == ""
    assert_one_error_line(err)
    assert "already holds result.npz, summary.json (use --force to overwrite)" in err
    assert {p: p.read_bytes() for p in run.iterdir()} == before


def test_view_missing_run_dir(workdir, capsys):
    rc, out, err = run_cli(capsys, ["view", str(workdir / "nowhere")])
    assert rc == 2
    assert_one_error_line(err)
    assert "nowhere" in err
    empty = workdir / "empty"
    empty.mkdir()
    rc, out, err = run_cli(capsys, ["view", str(empty)])
    assert rc == 2
    assert_one_error_line(err)


SUBPROCESS_CASES = [
    ("toml-syntax", "[problem\n", []),
    ("nan-set", None, ["--set", "agent.mass=nan"]),
]


def test_subprocess_no_traceback(tmp_path):
    """The installed entry point, in fresh interpreters (run side by side): exit 2, one line."""
    procs = []
    env = dict(os.environ, JAXADMM_NO_CACHE="1", JAX_PLATFORMS="cpu")
    for name, text, extra in SUBPROCESS_CASES:
        wd = tmp_path / name
        wd.mkdir()
        cfg = wd / "c.toml"
        cfg.write_text(text if text is not None else DI3.read_text())
        procs.append(
            (
                wd,
                subprocess.Popen(
                    [sys.executable, "-m", "jaxadmm.app.cli", "solve", "c.toml", *extra],
                    cwd=wd,
                    env=env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                ),
            )
        )
    for wd, p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 2, err
        assert "Traceback" not in err and "Traceback" not in out
        assert len(err.splitlines()) == 1, err
        assert err.startswith("jaxadmm: error: c.toml: ")
        assert listing(wd) == {"c.toml"}


# --- real (small) solves ---------------------------------------------------------------------


def test_solve_exit_codes_status_and_force(workdir, capsys):
    out_dir = workdir / "run"
    # not converged: one outer iteration at the config's tolerances -> exit 1, still saved
    rc, out, err = run_cli(capsys, ["solve", str(DI3), "--out", str(out_dir), *SMALL])
    assert rc == 1, err
    assert err == ""
    assert "status iteration cap" in out
    arrays, summary = io.load_result(out_dir)
    assert summary["status"] == "iteration cap" and summary["converged"] is False
    assert summary["outer_iterations"] == 1
    assert summary["max_violation"] > 1e-4  # the config's constraint_tolerance
    assert arrays["t"].shape == (5,) and arrays["agent_states"].shape[:2] == (3, 5)
    assert not [p for p in out_dir.iterdir() if p.name.endswith(".tmp")]

    # the same directory again without --force: refused before solving, untouched
    before = {p.name: p.read_bytes() for p in out_dir.iterdir()}
    rc, out, err = run_cli(capsys, ["solve", str(DI3), "--out", str(out_dir), *SMALL, *LOOSE])
    assert rc == 2 and out == ""
    assert_one_error_line(err)
    assert {p.name: p.read_bytes() for p in out_dir.iterdir()} == before

    # converged (loose tolerances, the same compiled shape) with --force: exit 0, overwritten
    rc, out, err = run_cli(
        capsys, ["solve", str(DI3), "--out", str(out_dir), "--force", "--quiet", *SMALL, *LOOSE]
    )
    assert rc == 0, err
    assert "status converged" in out and "outer   1" not in out
    arrays, summary = io.load_result(out_dir)
    assert summary["status"] == "converged" and summary["converged"] is True
    assert summary["max_violation"] <= 1e3
    json.loads((out_dir / "summary.json").read_text())  # strict JSON
    assert listing(workdir) == {
        "run",
        *(f"run/{n}" for n in ("result.npz", "summary.json", "trajectories.png", "violation.png")),
    }


def test_nan_guess_through_cli_is_saved_as_non_finite(workdir, capsys, monkeypatch):
    """A NaN initial guess (not expressible in a config) is reported, saved, exit 1."""
    import jax.numpy as jnp

    from jaxadmm.app import build

    real = build.from_config

    def nan_guess(config):
        team, data, guess = real(config)
        return team, data, build.Guess(guess.UL.at[0, 0].set(jnp.nan), guess.UA)

    monkeypatch.setattr(build, "from_config", nan_guess)
    rc, out, err = run_cli(capsys, ["solve", str(DI3), "--out", "run", *SMALL, *LOOSE])
    assert rc == 1, err
    assert "status non-finite" in out
    arrays, summary = io.load_result(workdir / "run")
    assert summary["status"] == "non-finite" and summary["converged"] is False
    assert summary["max_violation"] is None  # NaN is written as null (strict JSON)
    json.loads(
        (workdir / "run" / "summary.json").read_text(),
        parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"),
    )


def test_write_failure_after_solve_is_one_line(workdir, capsys, monkeypatch):
    def disk_full(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(io, "_stage", disk_full)
    rc, out, err = run_cli(capsys, ["solve", str(DI3), "--out", "run", "--quiet", *SMALL])
    assert rc == 2
    assert_one_error_line(err)
    assert "cannot write results" in err and "No space left" in err
    assert not (workdir / "run" / "result.npz").exists()
    assert not (workdir / "run" / "summary.json").exists()
