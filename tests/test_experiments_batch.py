"""The quick modes of the batch and throughput experiments (bench, bench_batch, gpu_bench and
its NLP transcription, ral20_scaling): tests/test_experiments.py's checks, in a file of their
own so that parallel test workers (pytest-xdist, one file each) share the load."""

import importlib.util
import sys

import numpy as np
from conftest import ROOT

import jaxadmm

sys.path.insert(0, str(ROOT / "experiments"))


def test_gpu_bench_quick():
    import gpu_bench

    rows = gpu_bench.main(["--quick"])
    methods = [(r["method"], r["dtype"]) for r in rows]
    names = ["jaxadmm joint (vmapped)", "jaxadmm admm (batch, chunks)", "jaxipm (vmapped)"]
    assert methods == [(m, "float64") for m in names]
    for r in rows:
        if r["method"] == "jaxipm (vmapped)" and "note" in r:  # no CUDA 13 GPU here
            assert r["note"].startswith("jaxipm not available here")
            continue
        assert r["problems"] == 2 and r["problems_per_s"] > 0 and r["peak_memory_mb"] > 0
    assert rows[0]["success"] == 1.0  # the joint solve


def test_transcription_is_the_joint_problem():
    """The NLP handed to jaxipm at the joint solve's plan of R19 C: its objective is the team's
    cost, its dynamics defects vanish, and its coupling rows and inequalities hold to the
    joint solve's tolerance."""
    from baselines import transcription

    from jaxadmm.app import build
    from jaxadmm.app import solve as solver
    from jaxadmm.team import joint
    from jaxadmm.team import model as tm

    config = jaxadmm.load_config()
    with build.precision(config):
        team, data, guess = build.from_config(config)
        s = config.solver
        sol, XL, UL, XA, UA = joint.solve(
            team,
            data,
            guess.UL,
            guess.UA,
            solver.joint_settings(config),
            max_outer_iterations=s["max_outer_iterations"],
            inner_max_iterations=s["joint_inner_max_iterations"],
        )
        nlp = transcription.transcribe(team, XL.shape[0])
        w = nlp.pack(XL, UL, XA, UA)
        back = nlp.unpack(w)
        for a, b in zip(back, (XL[1:], UL, XA[:, 1:], UA)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        cost = float(tm.team_cost(team, data, XL, UL, XA, UA))
        np.testing.assert_allclose(float(nlp.f(w, data)), cost, rtol=1e-12)
        c, d = np.asarray(nlp.c(w, data)), np.asarray(nlp.d(w, data))
        defects = c[: (XL.shape[0] - 1) * (XL.shape[1] + XA.shape[0] * XA.shape[2])]
        assert np.max(np.abs(defects)) < 1e-12
        assert np.max(np.abs(c)) <= float(sol.max_violation) + 1e-12
        assert d.size > 0 and np.max(d) <= float(sol.max_violation) + 1e-12
        # a perturbed plan is not feasible: the defects see every state
        w2 = w.at[5].add(1e-3)
        assert np.max(np.abs(np.asarray(nlp.c(w2, data))[: defects.size])) > 1e-4


def test_transcription_solved_by_scipy_reaches_the_joint_optimum():
    """SciPy's SLSQP on the transcribed NLP (R19 B with 2 agents, the free cable forces of the
    relaxation: SLSQP needs full-rank rows, and the 3-D alignment rows have rank 2) ends at
    the joint AL-iLQR's optimum, from the joint rollout of the config's guess."""
    import jax
    import scipy.optimize
    from baselines import transcription

    from jaxadmm.app import build
    from jaxadmm.app import solve as solver
    from jaxadmm.team import joint
    from jaxadmm.team import model as tm

    config = jaxadmm.load_config(
        ROOT / "configs" / "r19_3di_3d.toml",
        {("problem", "num_agents"): 2},
        [ROOT / "configs" / "overlays" / "r19_relaxed.toml"],
    )
    with build.precision(config):
        team, data, guess = build.from_config(config)
        s = config.solver
        sol, XL, UL, XA, UA = joint.solve(
            team,
            data,
            guess.UL,
            guess.UA,
            solver.joint_settings(config),
            max_outer_iterations=s["max_outer_iterations"],
            inner_max_iterations=s["joint_inner_max_iterations"],
        )
        assert int(sol.status) == 0
        optimum = float(tm.team_cost(team, data, XL, UL, XA, UA))
        X0L, X0A = tm.simulate(team, data, guess.UL, guess.UA)
        nlp = transcription.transcribe(team, XL.shape[0])
        f = jax.jit(lambda w: nlp.f(w, data))
        grad = jax.jit(jax.grad(lambda w: nlp.f(w, data)))
        c = jax.jit(lambda w: nlp.c(w, data))
        jac = jax.jit(jax.jacfwd(lambda w: nlp.c(w, data)))
        assert nlp.d(nlp.pack(XL, UL, XA, UA), data).size == 0  # the relaxation: no pull rows
        out = scipy.optimize.minimize(
            lambda w: float(f(w)),
            np.asarray(nlp.pack(X0L, guess.UL, X0A, guess.UA)),
            jac=lambda w: np.asarray(grad(w)),
            method="SLSQP",
            constraints=[
                dict(type="eq", fun=lambda w: np.asarray(c(w)), jac=lambda w: np.asarray(jac(w)))
            ],
            options=dict(maxiter=1000, ftol=1e-10),
        )
        assert out.success, out.message
        assert np.max(np.abs(np.asarray(c(out.x)))) < 1e-8
        np.testing.assert_allclose(float(f(out.x)), optimum, rtol=1e-6)


def test_bench_batch_quick():
    import bench_batch

    rows = bench_batch.main(["--quick", "--config", str(ROOT / "configs" / "r19_3di_3d.toml")])
    assert [r["size"] for r in rows] == [4]
    assert all(r["problems_per_s"] > 0 and r["loop_problems_per_s"] > 0 for r in rows)


def test_ral20_scaling_quick(tmp_path):
    import ral20_scaling

    rows = ral20_scaling.main(["--quick", "--out", str(tmp_path)])
    assert [(r["L"], r["method"]) for r in rows] == [(3, "admm"), (3, "joint")]
    assert all(r["success"] for r in rows), rows
    assert (tmp_path / "time_vs_L.png").stat().st_size > 1000
    assert "| 3 | admm |" in (tmp_path / "table.md").read_text()


def test_bench_quick():
    """bench.py --quick in a fresh process: it compiles a dozen programs, and a test worker
    that has compiled others before can run out of the kernel's memory maps (an abort inside
    XLA's compiler, `common.child_json`)."""
    import common

    rows, rc = common.child_json(ROOT / "experiments" / "bench.py", ["--quick"])
    assert rc == 0 and rows is not None, rc
    methods = [r["method"] for r in rows]
    by = dict(zip(methods, rows))
    ipopt_rows = ["casadi+ipopt (loop)", "casadi+ipopt (2 processes)"]
    tail = [m for m in methods if m not in ipopt_rows]
    assert tail[:5] == [
        "jaxadmm joint (loop)",
        "jaxadmm admm (loop)",
        "jaxadmm admm (batch 2, chunks)",
        "jaxadmm admm (batch 2, refill)",
        "jaxadmm admm (batch 2, resident)",
    ]
    assert tail[5].startswith("jaxadmm admm (batch 2, loop ×")
    assert tail[6:] == [
        "optax L-BFGS shooting + AL (batch 2)",
        "jaxadmm admm (batch 2, chunks, float32)",
    ]
    assert all(r["problems_per_s"] > 0 for r in rows)
    assert all(r["peak_rss_mb"] > 0 for r in rows)  # each row's own peak (no process rows)
    assert 0 < by["jaxadmm admm (batch 2, refill)"]["lane_utilisation"] <= 1
    assert 0 < by["jaxadmm admm (batch 2, resident)"]["lane_utilisation"] <= 1
    assert by[tail[5]]["lane_utilisation"] == 1
    f32 = by["jaxadmm admm (batch 2, chunks, float32)"]  # against the float64 chunks
    assert 0 <= f32["same_status_f64"] <= 1
    joint = by["jaxadmm joint (loop)"]
    assert joint["success"] == 1.0
    if importlib.util.find_spec("casadi") is not None:  # with CasADi the Ipopt row is there
        assert methods[0] == "casadi+ipopt (loop)"
    if methods[0] == "casadi+ipopt (loop)":  # the joint solve reaches Ipopt's cost or better
        assert joint["median_cost_gap"] < 0.05
        # Ipopt in 2 worker processes solves the same problems to the same optima
        assert methods[1] == "casadi+ipopt (2 processes)"
        parallel = by["casadi+ipopt (2 processes)"]
        assert parallel["success"] == by["casadi+ipopt (loop)"]["success"]
        assert abs(parallel["median_cost_gap"]) < 1e-6
        assert parallel["ratio_vs_ipopt_processes"] == 1.0
