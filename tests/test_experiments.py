"""Every script in experiments/ runs in its quick mode (so the examples never rot); the scripts
share experiments/common.py and take their settings from overlay files, not --set lists."""

import ast
import math
import re
import sys

import numpy as np
import pytest
from conftest import ROOT

EXPERIMENTS = ROOT / "experiments"
sys.path.insert(0, str(EXPERIMENTS))
SCRIPTS = sorted(p for p in EXPERIMENTS.glob("*.py") if p.name != "common.py")
SET_STRING = re.compile(r"^[a-z_]+\.[a-z_]+\s*=")  # 'section.key=value'


def _imports(path):
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level:
            out.add((node.module or "").split(".")[0])
    return out


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: p.stem)
def test_scripts_import_common_not_each_other(path):
    others = {p.stem for p in SCRIPTS} - {path.stem}
    imported = _imports(path)
    assert "common" in imported
    assert not imported & others, imported & others
    assert "sys" not in imported  # the path set-up lives in common.py


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: p.stem)
def test_scripts_pass_no_set_strings(path):
    strings = [
        n.value
        for n in ast.walk(ast.parse(path.read_text()))
        if isinstance(n, ast.Constant) and isinstance(n.value, str)
    ]
    assert not [t for t in strings if SET_STRING.match(t)]


def test_common_overlays_exist():
    import common

    for name in ("R19_BUDGET", "R19_TUNED", "BATCH_TUNED", "BATCH_CAPS"):
        assert getattr(common, name).is_file(), name
    for overlays in common.SCHEDULES.values():
        assert all(p.is_file() for p in overlays)
    for name in ("r19_3quad", "r19_3di_3d", "r19_2di_2d"):
        assert all(p.is_file() for p in common.schedule(name, "report"))


def test_reproduce_r19_quick(tmp_path):
    import reproduce_r19

    rows = reproduce_r19.main(["--quick", "--out", str(tmp_path)])
    by_method = {r["method"]: r for r in rows}
    assert set(by_method) == {
        "admm (report)",
        "joint (report)",
        "admm (default)",
        "joint (default)",
    }
    # the report's relaxation: its optimum pushes or pulls sideways, and the table says so
    assert by_method["joint (report)"]["status"] == "converged"
    assert not by_method["joint (report)"]["flyable"] and not by_method["admm (report)"]["flyable"]
    # the shipped config: flyable, ADMM within 1 % of the joint cost of the same problem, which
    # costs more than the relaxed one
    default, joint = by_method["admm (default)"], by_method["joint (default)"]
    assert default["status"] == "converged" and default["violation"] <= 1e-4
    assert default["flyable"] and joint["flyable"]
    assert default["cost"] <= 1.01 * joint["cost"]
    assert joint["cost"] >= by_method["joint (report)"]["cost"]
    assert (tmp_path / "r19_3di_3d" / "violation_all.png").stat().st_size > 1000
    assert (tmp_path / "r19_3di_3d" / "admm-report" / "summary.json").exists()


def test_presolve_quick():
    import presolve

    rows, robust = presolve.main(["--quick"])
    by_mode = {r["presolve"]: r for r in rows}
    assert set(by_mode) == {"none", "load", "team"}
    assert by_mode["team"]["status"] == 0 and abs(by_mode["team"]["gap"]) <= 0.01
    assert all(r["solve_ms"] > 0 for r in rows)
    team = [r for r in robust if r["presolve"] == "team"]
    assert team and all(r["converged"] == r["starts"] for r in team)


def test_bench_ilqr_quick():
    import bench_ilqr

    rows = bench_ilqr.main(["--quick"])
    assert [r["b"] for r in rows] == [1, 3]
    assert all(r["per_iteration_ms"] > 0 for r in rows)


def test_agent_sharding_quick():
    import agent_sharding

    rows = agent_sharding.main(["--quick"])
    assert [(r["agents"], r["devices"]) for r in rows] == [(4, 1), (4, 2)]
    # 3 outer iterations each (the cap); the plans agree only to the rounding that the
    # quadrotors' ill-conditioned first subproblems amplify (tests/test_agent_sharding.py
    # checks the equality on a well-conditioned team)
    assert [r["outer"] for r in rows] == [3, 3]
    assert all(r["solve_s"] > 0 and math.isfinite(r["cost"]) for r in rows)


def test_bench_admm_quick():
    import bench_admm

    rows = bench_admm.main(["--quick", "--config", str(ROOT / "configs" / "r19_3di_3d.toml")])
    assert {r["method"] for r in rows} == {"admm", "admm-parallel", "joint"}
    joint = next(r for r in rows if r["method"] == "joint")
    assert joint["status"] == 0


@pytest.mark.ipopt
def test_ipopt_baseline_imports_or_skips():
    pytest.importorskip("casadi")
    from baselines import ipopt_joint

    res = ipopt_joint.solve_joint("B", init="straight_line")
    assert res["success"]
    assert res["cost"] == pytest.approx(3.434193, rel=1e-5)


def test_ral20_scenarios_quick(tmp_path):
    import ral20_scenarios

    rows = ral20_scenarios.main(["--quick", "--out", str(tmp_path)])
    assert rows[0]["status"] == "converged" and rows[0]["worst_limit"] <= 1e-4
    assert (tmp_path / "doorway" / "admm" / "summary.json").exists()


def test_generated_teams_quick(tmp_path):
    import generated_teams

    out = tmp_path / "teams.md"
    rows = generated_teams.main(["--quick", "--out", str(out)])
    assert [r["method"] for r in rows] == ["admm", "joint, cold", "joint from ADMM"]
    assert len({r["team"] for r in rows}) == 1
    admm, cold, warm = rows
    # the gap is to the best converged joint solve: one of them is at 0, neither is below
    assert cold["converged"] and warm["converged"]
    assert min(cold["gap"], warm["gap"]) == 0.0 and min(cold["gap"], warm["gap"], 0.0) == 0.0
    assert cold["realizable"]
    # "within 1 %" needs the solver's own convergence
    assert admm["within_1pct"] == (admm["converged"] and admm["gap"] <= 0.01)
    text = out.read_text()
    assert "| g00-" in text and "of 1 converged" in text


def test_generated_teams_set_is_checked_before_any_solve(tmp_path, capsys):
    import generated_teams

    assert generated_teams._overrides(["solver.penalty_hold_iterations=0"]) == {
        ("solver", "penalty_hold_iterations"): 0
    }
    out = tmp_path / "teams.md"
    with pytest.raises(SystemExit) as e:
        generated_teams.main(["--out", str(out), "--set", "solver.penalty_hold=0"])
    assert e.value.code == 2 and not out.exists()
    assert "solver.penalty_hold: unknown key" in capsys.readouterr().err


def test_penalty_study_quick():
    import penalty_study

    rows, stops = penalty_study.main(["--quick"])
    assert len(rows) == len(penalty_study.CONSTANT)
    # constant penalties never stop (tolerance 0); the unheld geometric schedule stops
    assert all(np.isfinite(r["cost"]) and r["violation"] > 0 for r in rows)
    previous = stops[0]
    assert previous["status"] == 0 and previous["violation"] <= 1e-4


def test_startup_quick():
    import startup

    rows = startup.main(["--quick"])
    runs = [r["run"] for r in rows]
    assert runs[:2] == ["import jax", "import jaxadmm"]
    assert runs[2:4] == ["solve, caches off", "solve, first (empty cache)"]
    assert runs[4].startswith("solve, cached")
    assert all(r["wall_s"] > 0 for r in rows)


def test_mpc_bench_quick():
    import mpc_bench

    rows = mpc_bench.main(["--quick"])
    assert [r["variant"] for r in rows] == list(mpc_bench.VARIANTS)
    defaults, slow_growth, budget, cold = rows
    assert budget["warm_outer"] == 15
    # the cold reference solves the warm replans' problems from the same states: every warm
    # replan converges, within 1 % of its cost (warm starts take more outer iterations than
    # cold ones here; tests/test_mpc.py checks that they take fewer at tight tolerances)
    assert defaults["converged"] == 3 and defaults["cold_outer"] > 0
    assert defaults["max_gap_pct"] <= 1.0
    assert cold["converged"] == 3 and cold["warm_outer"] > 0
    # the warm replans' faster penalty growth (the default) takes fewer outer iterations
    assert slow_growth["converged"] == 3
    assert defaults["warm_outer"] < slow_growth["warm_outer"]
    assert all(r["replans"] == 3 and r["warm_ms"] > 0 for r in rows)


def test_handover_quick(tmp_path):
    import handover

    out = tmp_path / "handover.md"
    rows = handover.main(["--quick", "--out", str(out)])
    assert [r["variant"] for r in rows] == ["cold", "ADMM multipliers"]
    cold, warm = rows
    assert cold["converged"] and cold["K"] == 0
    assert warm["K"] == 5 and warm["admm_status"] == "iteration cap"
    # both end at a converged joint plan of R19 B: the gap is to the lower of the two
    assert warm["converged"] and warm["violation"] <= 1e-6
    assert min(cold["gap"], warm["gap"]) == 0.0
    assert "Command: `python experiments/handover.py --quick`" in out.read_text()


def test_sensitivity_admm_quick():
    import jax
    import jax.numpy as jnp
    import sensitivity_admm as sa

    import jaxadmm
    from jaxadmm.app import build
    from jaxadmm.app import solve as solver
    from jaxadmm.core import ilqr
    from jaxadmm.team import admm, sensitivity, subproblems

    rows = sa.main(["--quick", "--terms", "agents"])
    assert [r["outer"] for r in rows] == [sa.QUICK_OUTER] * 3
    assert all(math.isfinite(r["cost"]) for r in rows)
    _, config = sa.generated_config(sa.QUICK_TEAM, {"solver": {"max_outer_iterations": 3}})
    # without the sensitivities the host loop is ADMM's own (load first, no coordination, the
    # coordination's inner caps): the same iterates
    plain = {"coordination": "none", "inner_max_iterations": 100}
    ref = jaxadmm.solve(config.replace(solver=plain), "admm")
    np.testing.assert_allclose(rows[0]["costs"], ref.history["cost"][:3], rtol=1e-8)
    # with the agents' term from the first outer iteration it is the package's coordinated
    # solve (`jaxadmm/team/sensitivity.py`, compiled into ADMM's step)
    coordinated = config.replace(
        solver={
            "sensitivity_start": 0,
            "sensitivity_weight": 0.3,
            "sensitivity_penalty_scaling": 1.05,
        }
    )
    ref = jaxadmm.solve(coordinated, "admm")
    assert ref.summary()["coordination"] == "sensitivity"
    np.testing.assert_allclose(rows[2]["costs"], ref.history["cost"][:3], rtol=1e-8)
    # --terms agents drops only the load's term h, which is zero in the first outer iteration
    # (it is taken from the agents' solves): the same first iterate as with both terms, then
    # another one
    both = sa.run(config, on=True, terms="both")["costs"]
    np.testing.assert_allclose(rows[2]["costs"][0], both[0], rtol=1e-10)
    assert abs(rows[2]["costs"][1] - both[1]) > 1e-8 * abs(both[1])
    # the sensitivities are the gradients of the other block's AL objective through its
    # dynamics: central differences of the objectives, at the presolve's iterate
    with build.precision(config):
        team, data, guess = build.from_config(config)
        settings = solver.admm_settings(config)
        it = admm.init(team, data, guess.UL, guess.UA, settings, presolve="team").state
        XL, UL, XA, UA, lam, mu = it.XL, it.UL, it.XA, it.UA, it.lam, it.mu
        g = sa.load_sensitivity(team, data, XA, UA, lam, mu, UL)
        h = sa.agents_sensitivity(team, data, XL, UL, XA, lam, mu, UA)
        W, WL, eps = XA[:, :, : team.dim], XL[:, : team.dim], 1e-6
        JL = lambda W: sensitivity.load_objective(team, data, XA, UA, lam, mu, UL, W)
        ad = subproblems._agent_data(team, data, XL, UL, XA, lam, mu)
        P = sa.AgentWithInputs(team)

        def JA(WL):
            one = lambda d, x0, U: ilqr.objective(P, (d, WL), ilqr.rollout(P, (d, WL), x0, U), U)
            return jnp.sum(jax.vmap(one)(ad, data.x0_agents, UA))

        for i, k, j in ((0, 5, 2), (2, 9, 0)):
            e = jnp.zeros_like(W).at[i, k, j].set(eps)
            fd = (JL(W + e) - JL(W - e)) / (2 * eps)
            assert abs(float(g[i, k, j]) - float(fd)) <= 1e-5 * (1 + abs(float(fd)))
            e = jnp.zeros_like(WL).at[k, j].set(eps)
            fd = (JA(WL + e) - JA(WL - e)) / (2 * eps)
            assert abs(float(h[k, j]) - float(fd)) <= 1e-5 * (1 + abs(float(fd)))
        assert float(jnp.abs(g).max()) > 0 and float(jnp.abs(h).max()) > 0
