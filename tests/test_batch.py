"""Batches: the formation sampler, one compiled vmapped ADMM solve over a problem axis
equal to single solves, chunking and padding, the `jaxadmm batch` command, sharding.

Compiled shapes are kept to a minimum (3-D double integrators, 5 knots): one single-problem
solve, chunks of 3 and of 4 problems in this process, a chunk of 4 sharded over 4 CPU
devices in a subprocess, and over 2 processes (`--processes 2`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import types

import jax
import numpy as np
import pytest
from conftest import CONFIGS, ROOT, r19, report_overlay

import jaxadmm
from jaxadmm.app import batch, cli
from jaxadmm.app import results as io
from jaxadmm.app.config import ConfigError

DI3 = CONFIGS / "r19_3di_3d.toml"
RANGES = [
    "batch.radius=[0.7, 1.1]",
    "batch.height=[1.0, 1.6]",
    "batch.azimuth_offset=[0, 1]",
    "batch.goal_distance=[5, 10]",
    "batch.goal_heading=[-0.5, 0.5]",
    "batch.load_mass=[0.5, 1.5]",
    "batch.agent_mass=[0.8, 1.2]",
]
TUNED = CONFIGS / "overlays" / "batch_tuned.toml"
CAPS = CONFIGS / "overlays" / "batch_caps.toml"
SMALL = [
    "problem.knots=5",
    "solver.constraint_tolerance=1e-6",  # the 4 problems below: 14-16 outer iterations
    "solver.max_outer_iterations=15",
    "solver.inner_max_iterations=10",
    "solver.inner_first_max_iterations=30",
]
OVERRIDES = SMALL + RANGES
NUM, SEED = 4, 1
FIELDS = ("load_states", "load_controls", "agent_states", "agent_controls")


def config(extra=()):
    return r19("r19_3di_3d", OVERRIDES + list(extra), overlays=[TUNED])


# --- sampler and [batch] validation (nothing compiled) ---------------------------------------


def test_sampler_ranges_and_reproducibility():
    c = config()
    s = batch.sample_formations(c, 200, seed=3)
    for key, (lo, hi) in (
        ("radius", (0.7, 1.1)),
        ("height", (1.0, 1.6)),
        ("azimuth_offset", (0, 1)),
        ("goal_distance", (5, 10)),
        ("goal_heading", (-0.5, 0.5)),
        ("load_mass", (0.5, 1.5)),
        ("agent_mass", (0.8, 1.2)),
    ):
        v = s[key]
        assert v.shape == (200,) and np.all((v >= lo) & (v <= hi)), key
        assert np.ptp(v) > 0.5 * (hi - lo), key  # actually spread over the range
    np.testing.assert_allclose(s["cable_length"], np.hypot(s["radius"], s["height"]))
    disp = s["load_goal"] - s["load_start"]
    np.testing.assert_allclose(np.hypot(disp[:, 0], disp[:, 1]), s["goal_distance"])
    np.testing.assert_allclose(np.arctan2(disp[:, 1], disp[:, 0]), s["goal_heading"])
    np.testing.assert_allclose(disp[:, 2], 0.0)
    # the same seed gives the same problems; problem i does not depend on num
    again = batch.sample_formations(c, 200, seed=3)
    fewer = batch.sample_formations(c, 7, seed=3)
    other = batch.sample_formations(c, 200, seed=4)
    for k in s:
        np.testing.assert_array_equal(s[k], again[k])
        np.testing.assert_array_equal(s[k][:7], fewer[k])
    assert not np.allclose(s["radius"], other["radius"])
    # the seed defaults to batch.seed
    np.testing.assert_array_equal(
        batch.sample_formations(config(["batch.seed=3"]), 5)["radius"], s["radius"][:5]
    )
    # a parameter without a range keeps the config's value; a cable-length range sets heights
    fixed = r19("r19_3di_3d", SMALL + ["batch.cable_length=[2.0, 2.5]"], overlays=[TUNED])
    f = batch.sample_formations(fixed, 50, seed=0)
    np.testing.assert_array_equal(f["radius"], fixed.formation["radius"])
    np.testing.assert_array_equal(f["load_mass"], fixed.load["mass"])
    np.testing.assert_allclose(f["goal_distance"], 10.0)
    np.testing.assert_allclose(np.hypot(f["radius"], f["height"]), f["cable_length"])
    assert np.all((f["cable_length"] >= 2.0) & (f["cable_length"] <= 2.5))
    # every sample is a valid config with the sampled numbers
    cfgs = batch.problem_configs(c, batch.sample_formations(c, 3, seed=3))
    assert cfgs[1].formation["radius"] == s["radius"][1]
    assert cfgs[1].load["mass"] == s["load_mass"][1]
    assert cfgs[1].formation["load_goal"] == s["load_goal"][1].tolist()


@pytest.mark.parametrize(
    "extra, field",
    [
        (["batch.radius=[1.1, 0.7]"], "batch.radius"),
        (["batch.load_mass=[1.0, 2.0, 3.0]"], "batch.load_mass"),
        (["batch.load_mass=[0.0, 2.0]"], "batch.load_mass"),
        (["batch.cable_length=[2.0, 3.0]"], "batch.cable_length"),  # and a height range
        (
            [
                "batch.radius=[0.2, 0.5]",
                "problem.agent=quadrotor",
                "agent.Q=0.01",
                "agent.R=1e-4",
                "agent.Qf=1e3",
            ],
            "batch.radius",
        ),  # quadrotors collide
        (["batch.chunk_size=0"], "batch.chunk_size"),
        (["batch.scheduler=greedy"], "batch.scheduler"),
        (["batch.refill_every=0"], "batch.refill_every"),
        (["batch.threads=-1"], "batch.threads"),
        (["batch.bogus=1"], "batch.bogus"),
    ],
)
def test_bad_batch_sections(extra, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        config(extra)
    with pytest.raises(ConfigError, match="cable_length"):
        r19(
            "r19_3di_3d",
            SMALL + ["batch.radius=[0.5, 2.0]", "batch.cable_length=[1.5, 3.0]"],
            overlays=[TUNED],
        )


def test_package_face():
    """What the CLI, the experiments and the tests use stays importable from the package."""
    from jaxadmm.app.config import BATCH_SCHEDULERS

    for name in (
        "BatchResult",
        "solve_batch",
        "save_batch",
        "check_writable",
        "sample_formations",
        "problem_configs",
        "resolve_devices",
        "chunk_shape",
        "pick_scheduler",
    ):
        assert hasattr(batch, name), name
    # "auto" names one of the four schedulers (`pick_scheduler`)
    assert set(batch.SCHEDULERS) == set(BATCH_SCHEDULERS) - {"auto"}
    assert batch.BATCH_FILES == (io.BATCH_NPZ, io.BATCH_SUMMARY_JSON)


def test_loop_scheduler_runs_on_one_device():
    d = jax.devices()[0]
    with pytest.raises(ConfigError, match=r"batch\.scheduler: 'loop' runs on one device"):
        batch.solve_batch(config(), 2, devices=[d, d], scheduler="loop", progress=False)


def test_the_automatic_scheduler_loops_on_one_cpu_and_vmaps_elsewhere():
    d = jax.devices()[0]
    assert d.platform == "cpu"
    assert batch.pick_scheduler("auto", [d]) == "loop"
    assert batch.pick_scheduler("auto", [d, d]) == "chunks"
    gpu = types.SimpleNamespace(platform="gpu")
    assert batch.pick_scheduler("auto", [gpu]) == "chunks"
    for name in ("chunks", "refill", "resident", "loop"):
        assert batch.pick_scheduler(name, [d]) == name
    assert config().batch["scheduler"] == "auto"
    # the default batch on this one CPU device runs the loop scheduler and says so
    r = batch.solve_batch(config(), 2, seed=SEED, progress=False)
    assert r.scheduler == "loop" and r.summary()["scheduler"] == "loop"


# --- solves --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def results():
    """The same 4 problems on 3 lanes (the fourth takes the first lane that stops) and on 4,
    by the chunks scheduler in chunks of 3 (the second one padded), by single solves, and on 3
    lanes refilled inside one compiled program."""
    c = config()
    return {
        3: batch.solve_batch(c, NUM, seed=SEED, chunk_size=3, progress=False, scheduler="refill"),
        4: batch.solve_batch(c, NUM, seed=SEED, chunk_size=4, progress=False, scheduler="chunks"),
        "chunks": batch.solve_batch(
            c, NUM, seed=SEED, chunk_size=3, progress=False, scheduler="chunks"
        ),
        "loop": batch.solve_batch(
            c, NUM, seed=SEED, progress=False, scheduler="loop", chunk_size=3
        ),
        "resident": batch.solve_batch(
            c, NUM, seed=SEED, chunk_size=3, progress=False, scheduler="resident"
        ),
    }


def test_batched_equals_single_solves(results):
    r = results[3]
    assert (r.chunk_size, r.devices, r.num_problems) == (3, 1, NUM)
    outer = [s.outer_iterations for s in r.solutions]
    # lanes stopped at different outer iterations: the finished ones were frozen
    assert len(set(outer)) > 1, outer
    arrays = r.arrays()
    for i, cfg in enumerate(batch.problem_configs(r.config, r.samples)):
        one = jaxadmm.solve(cfg)
        # the loop scheduler calls the single solve's own executable: exactly equal
        looped = results["loop"].solutions[i]
        assert (looped.status, looped.outer_iterations) == (one.status, one.outer_iterations)
        for k in FIELDS:
            np.testing.assert_array_equal(getattr(looped, k), getattr(one, k), err_msg=k)
        got = r.solutions[i]
        assert (got.status, got.outer_iterations) == (one.status, one.outer_iterations)
        for k in FIELDS:
            np.testing.assert_allclose(getattr(got, k), getattr(one, k), rtol=0, atol=1e-8)
        for k, h in one.history.items():
            np.testing.assert_allclose(got.history[k], h, rtol=0, atol=1e-8)
        assert got.cost == pytest.approx(one.cost, abs=1e-8)
        assert got.max_violation == pytest.approx(one.max_violation, abs=1e-8)
        assert io.summary(got)["model"] == io.summary(one)["model"]
        assert io.summary(got)["load_goal"] == pytest.approx(io.summary(one)["load_goal"])
        # padded histories: NaN past each problem's last outer iteration
        assert np.all(np.isnan(arrays["violation_history"][i, got.outer_iterations :]))
        assert np.all(np.isfinite(arrays["violation_history"][i, : got.outer_iterations]))


def test_lanes_refill_and_chunks_agree(results):
    """3 lanes (refilled), 4 lanes and the chunks scheduler give the same results."""
    a, b, c = results[3].arrays(), results[4].arrays(), results["chunks"].arrays()
    assert results[4].chunk_size == 4
    assert (results[3].scheduler, results["chunks"].scheduler) == ("refill", "chunks")
    assert set(a) == set(b) == set(c)
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-8, err_msg=k)
        np.testing.assert_allclose(a[k], c[k], rtol=0, atol=1e-8, err_msg=k)
    # work accounting: lane iterations computed = C for the first outer iteration of each
    # group of C started problems + C·refill_every per advance call (refill), or C per outer
    # iteration of each chunk's slowest problem (chunks); utilisation = needed / computed
    outer = a["outer_iterations"]
    every = results[3].config.batch["refill_every"]
    r, ch = results[3], results["chunks"]
    assert (r.lane_iterations - 2 * 3) % (3 * every) == 0
    assert r.lane_iterations >= outer.sum() and ch.lane_iterations >= outer.sum()
    assert ch.lane_iterations == 3 * (outer[:3].max() + outer[3])
    assert r.lane_utilisation == pytest.approx(outer.sum() / r.lane_iterations)
    assert r.summary()["lane_utilisation"] == r.lane_utilisation
    assert r.summary()["scheduler"] == "refill"
    # the loop scheduler computes exactly what the problems need
    lp = results["loop"]
    assert lp.lane_iterations == outer.sum() and lp.lane_utilisation == 1.0
    for k in a:
        np.testing.assert_allclose(lp.arrays()[k], a[k], rtol=0, atol=1e-8, err_msg=k)
    # in-graph refill: the same results; every problem started once, then 3 lanes ·
    # refill_every per pass of its loop
    rs = results["resident"]
    assert rs.scheduler == "resident" and rs.summary()["scheduler"] == "resident"
    for k in a:
        np.testing.assert_allclose(rs.arrays()[k], a[k], rtol=0, atol=1e-8, err_msg=k)
    assert (rs.lane_iterations - NUM) % (3 * every) == 0
    assert rs.lane_iterations >= outer.sum()
    assert [s.solve_time_s for s in rs.solutions] == pytest.approx([rs.solve_time_s / NUM] * NUM)
    # the chunk never exceeds the number of problems
    assert batch.chunk_shape(3, 64, 1) == 3 and batch.chunk_shape(3, 64, 4) == 4
    assert batch.chunk_shape(100, 64, 3) == 66


# the vmapped and the single programs round differently; over a quadrotor run the second
# block's full declined steps (`ilqr.take_declined_step`) carry that to about 2e-7 (measured:
# 4e-8 with JAX 0.10, 1.6e-7 with JAX 0.12); the costs agree to 1e-12
QUADROTOR_BATCH_TOL = 1e-6


def test_quadrotor_batch_equals_single_solves():
    """3 quadrotors (N = 15, the batch_tuned and batch_caps overlays), 3 sampled
    formations on 3 lanes, each equal to its single solve: the same status and outer
    iterations, trajectories to QUADROTOR_BATCH_TOL, the cost to 1e-8."""
    c = jaxadmm.load_config(
        None,
        [
            "batch.radius=[0.8, 1.1]",
            "batch.height=[1.1, 1.5]",
            "batch.goal_distance=[5, 10]",
            "batch.goal_heading=[-3, 3]",
        ],
        overlays=[report_overlay("r19_3quad"), TUNED, CAPS],
    )
    r = batch.solve_batch(c, 3, seed=2, progress=False, scheduler="chunks")
    assert r.num_converged == 3
    for got, cfg in zip(r.solutions, batch.problem_configs(r.config, r.samples)):
        one = jaxadmm.solve(cfg)
        assert (got.status, got.outer_iterations) == (one.status, one.outer_iterations)
        for k in FIELDS:
            np.testing.assert_allclose(
                getattr(got, k), getattr(one, k), rtol=0, atol=QUADROTOR_BATCH_TOL, err_msg=k
            )
        assert got.cost == pytest.approx(one.cost, abs=1e-8)


SHARDED = """
import sys, numpy as np, jax, jaxadmm
from jaxadmm.app import batch
assert len(jax.devices()) == 4, jax.devices()
c = jaxadmm.load_config(sys.argv[1], sys.argv[4:], overlays=sys.argv[3].split(","))
for scheduler in ("chunks", "refill", "resident"):
    r = batch.solve_batch(c, {num}, seed={seed}, chunk_size=4, progress=False,
                          scheduler=scheduler)
    assert (r.devices, r.chunk_size) == (4, 4)
    np.savez(sys.argv[2] + scheduler + ".npz", **r.arrays())
"""


def test_sharded_equals_unsharded(results, tmp_path):
    out = tmp_path / "sharded_"
    env = dict(
        os.environ,
        XLA_FLAGS="--xla_force_host_platform_device_count=4",
        JAX_PLATFORMS="cpu",
        JAXADMM_NO_CACHE="1",
    )
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            SHARDED.format(num=NUM, seed=SEED),
            str(DI3),
            str(out),
            f"{report_overlay('r19_3di_3d')},{TUNED}",
        ]
        + OVERRIDES,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ref = results[4].arrays()
    for scheduler in ("chunks", "refill", "resident"):
        with np.load(f"{out}{scheduler}.npz") as z:
            assert set(z.files) == set(ref)
            for k in ref:
                np.testing.assert_allclose(
                    z[k], ref[k], rtol=0, atol=1e-8, err_msg=f"{scheduler} {k}"
                )


def test_two_processes_equal_one(results, tmp_path):
    """`--processes 2`: two local processes in one JAX distributed group, the 4 lanes sharded
    over their 2 CPU devices, give the arrays of the 4 lanes solved in this process."""
    out = tmp_path / "two"
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAXADMM_NO_CACHE="1")
    env.pop("XLA_FLAGS", None)  # one device per process
    proc = subprocess.run(
        [sys.executable, "-m", "jaxadmm", *cli_args(out, "--processes", "2")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    ref = results[4]
    assert proc.returncode == (0 if ref.num_converged == NUM else 1), proc.stderr[-3000:]
    summary = json.loads((out / "batch_summary.json").read_text())
    assert (summary["devices"], summary["chunk_size"]) == (2, 4)
    assert summary["num_converged"] == ref.num_converged
    ref = ref.arrays()
    with np.load(out / "batch.npz") as z:
        assert set(z.files) == set(ref)
        for k in ref:
            np.testing.assert_allclose(z[k], ref[k], rtol=0, atol=1e-8, err_msg=k)


# --- command line --------------------------------------------------------------------------


def cli_args(out, *extra):
    sets = [a for o in OVERRIDES for a in ("--set", o)]
    return [
        "batch",
        str(DI3),
        "--num",
        str(NUM),
        "--seed",
        str(SEED),
        "--chunk",
        "3",
        "--out",
        str(out),
        "--quiet",
        "--overlay",
        str(report_overlay("r19_3di_3d")),
        "--overlay",
        str(TUNED),
        *sets,
        *extra,
    ]


def test_cli_batch_files_and_exit_codes(results, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("JAXADMM_NO_CACHE", "1")
    out = tmp_path / "b"
    rc = cli.main(cli_args(out))
    r = results[3]
    assert rc == (0 if r.num_converged == NUM else 1) == 1  # some hit the iteration cap
    names = {p.name for p in out.iterdir()}
    assert names == {
        "batch.npz",
        "batch_summary.json",
        "batch_success.png",
        "batch_distributions.png",
    }
    summary = json.loads((out / "batch_summary.json").read_text())
    assert summary["num_problems"] == NUM and summary["chunk_size"] == 3
    assert summary["devices"] == 1
    assert summary["success_rate"] == pytest.approx(r.success_rate)
    for key in ("solve_time_s", "compile_time_s", "problems_per_second", "num_converged"):
        assert key in summary
    p = summary["problems"]
    assert len(p) == NUM
    for i, entry in enumerate(p):
        for key in (
            "status",
            "converged",
            "outer_iterations",
            "cost",
            "max_violation",
            "max_cable_length_error_m",
            "model",
            "load_start",
            "load_goal",
        ):
            assert key in entry
        assert entry["outer_iterations"] == r.solutions[i].outer_iterations
        assert entry["model"]["load_mass"] == pytest.approx(r.samples["load_mass"][i])
        assert entry["model"]["cable_length"] == pytest.approx([r.samples["cable_length"][i]] * 3)
    with np.load(out / "batch.npz") as z:
        assert z["agent_states"].shape == (NUM, 3, 5, 6)
        assert z["t"].shape == (NUM, 5)
        assert z["radius"].shape == (NUM,)
        np.testing.assert_allclose(z["agent_states"], r.arrays()["agent_states"], atol=1e-8)
    from jaxadmm.viewer import load_batch

    runs = load_batch(out)
    assert len(runs) == NUM and runs[2].num_agents == 3
    # an existing batch is refused without --force (nothing touched), replaced with it
    before = (out / "batch.npz").stat().st_mtime_ns
    capsys.readouterr()
    assert cli.main(cli_args(out)) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "--force" in err
    assert (out / "batch.npz").stat().st_mtime_ns == before
    # loose tolerances (numbers only: the same compiled shape): every problem converges
    loose = [
        "--set",
        "solver.constraint_tolerance=1e3",
        "--set",
        "solver.dual_tolerance=1e6",
        "--force",
    ]
    assert cli.main(cli_args(out, *loose)) == 0
    assert json.loads((out / "batch_summary.json").read_text())["success_rate"] == 1.0


@pytest.mark.parametrize(
    "extra",
    [
        ["--num", "0"],
        ["--chunk", "0"],
        ["--devices", "9"],
        ["--method", "joint"],
        ["--set", "batch.radius=[2, 1]"],
        ["--set", "solver.method=joint"],
        ["--set", "batch.goal_heading=[0, 1]", "--set", "batch.bogus=2"],
        ["--num", "many"],
        ["--processes", "0"],
        ["--processes", str(NUM + 1)],
        ["--process-id", "0"],
        ["--coordinator", "127.0.0.1:8476"],
        ["--processes", "2", "--process-id", "2", "--coordinator", "127.0.0.1:8476"],
        ["--processes", "2", "--process-id", "0", "--coordinator", "no-port"],
        ["--processes", "2", "--coordinator-timeout", "0"],
        # nothing listens on the coordinator's port: one line, before JAX is initialised
        [
            "--processes",
            "2",
            "--process-id",
            "1",
            "--coordinator",
            f"127.0.0.1:{batch.processes.free_port()}",
            "--coordinator-timeout",
            "0.5",
        ],
    ],
)
def test_cli_batch_bad_input(tmp_path, capsys, extra, monkeypatch):
    monkeypatch.setattr(batch, "solve_batch", lambda *a, **k: pytest.fail("solved"))
    out = tmp_path / "bad"
    rc = cli.main(cli_args(out, *extra))
    err = capsys.readouterr().err
    assert rc == 2
    assert len(err.splitlines()) == 1 and err.startswith("jaxadmm: error: "), err
    assert "Traceback" not in err
    assert not out.exists()
