"""experiments/admm_convergence.py: the levers' configs (every problem, no solve) and its quick
mode (R19 B, the defaults and two levers, with the joint optimum)."""

import math
import sys

import pytest
from conftest import ROOT

sys.path.insert(0, str(ROOT / "experiments"))

import admm_convergence as ac  # noqa: E402
import common  # noqa: E402

COLUMNS = (
    "problem",
    "lever",
    "setting",
    "status",
    "outer",
    "inner",
    "solve_ms",
    "cost",
    "gap",
    "flyable",
    "stationarity",
    "stationary",
)


@pytest.fixture(scope="module")
def quick():
    return ac.main(["--quick"])


def _base(label):
    return common.load(ac.PROBLEMS[label][0], overrides=ac.baseline_overrides(label))


@pytest.mark.parametrize("label", ac.TABLE)
def test_every_lever_changes_one_thing_and_keeps_the_budget(label):
    base = _base(label)
    assert base.solver["dual_tolerance"] == 1e-3
    assert base.solver["max_outer_iterations"] == ac.CAPS.get(label, 300)
    names = []
    for name in ac.LEVERS:
        v = ac.variant(label, name, base)
        if v is None:
            continue
        names.append(name)
        setting, config, method = v
        assert config.solver["dual_tolerance"] == 1e-3, (label, name)
        assert config.solver["max_outer_iterations"] == base.solver["max_outer_iterations"]
        assert config.problem == base.problem  # the problem is the same, only the solver
        changed = {k for k in base.solver if config.solver[k] != base.solver[k]}
        if name == "order":
            assert method == "admm-parallel" and not changed
        else:
            assert method == "admm" and changed, (label, name)
            assert "->" in setting or setting.endswith(".toml")
    # every lever applies (the agent start and the second solve to quadrotor teams only): no
    # config carries a schedule of its own
    quadrotors = base.problem["agent"] == "quadrotor"
    starts = ("agent start", "second solve")
    assert names == [n for n in ac.LEVERS if quadrotors or n not in starts]


def test_levers_turn_the_config_s_setting_the_other_way():
    A, B, door = _base("R19 A"), _base("R19 B"), _base("doorway")
    assert ac.lever("penalty hold", A.solver)[1] == {("solver", "penalty_hold_iterations"): 0}
    unheld = {**B.solver, "penalty_hold_iterations": 0}
    assert ac.lever("penalty hold", unheld)[1] == {("solver", "penalty_hold_iterations"): 50}
    assert ac.lever("presolve", door.solver)[0] == "team -> off"
    assert ac.lever("presolve", {**A.solver, "presolve": False})[0] == "off -> team"
    assert ac.lever("inner tolerance", A.solver)[0] == "1e-06 -> 1e-03"
    loose = {**door.solver, "inner_cost_tolerance": 1e-4}
    assert ac.lever("inner tolerance", loose)[0] == "1e-04 -> 1e-06"
    assert ac.lever("penalty schedule", B.solver)[1] == {("solver", "penalty_schedule"): "adaptive"}
    # inner caps: plain ADMM's inexact inner solves <-> the sensitivity coordination's solved ones
    for label, base in (("R19 B", B), ("doorway", door)):  # the doorway: position copies, plain
        setting, config, _ = ac.variant(label, "inner caps", base)
        assert setting == "5/100 -> 100/same (cap/first cap)"
        assert config.inner_caps("admm") == (100, 100)
    setting, overrides, _ = ac.lever("inner caps", door.solver, (100, 100))
    assert setting == "100/same -> 5/100 (cap/first cap)"
    assert overrides == {
        ("solver", "inner_max_iterations"): 5,
        ("solver", "inner_first_max_iterations"): 100,
    }
    # first-knot penalty: the force model's stiffer first knot <-> uniform penalties
    setting, config, _ = ac.variant("R19 B", "first-knot penalty", B)
    assert setting == "10 -> 1" and config.first_knot_ratio() == 1.0
    setting, config, _ = ac.variant("doorway", "first-knot penalty", door)
    assert setting == "1 -> 10" and config.first_knot_ratio() == 10.0
    # Newton-row penalty: the resolved ratio (0.1 force, 0.03 tension) <-> 1
    setting, config, _ = ac.variant("doorway", "Newton-row penalty", door)
    assert setting == "0.03 -> 1" and config.newton_ratio() == 1.0
    setting, overrides, _ = ac.lever("Newton-row penalty", B.solver, newton=1.0)
    assert setting == "1 -> 0.03" and overrides == {("solver", "newton_penalty_ratio"): 0.03}
    # agent start: the quadrotors' tracking start <-> their level rollout
    setting, config, _ = ac.variant("doorway", "agent start", door)  # the tension model
    assert setting == "rollout -> tracking" and config.agent_start() == "tracking"
    setting, config, _ = ac.variant("R19 C", "agent start", _base("R19 C"))
    assert setting == "tracking -> rollout" and config.agent_start() == "rollout"
    assert ac.variant("R19 B", "agent start", B) is None
    # second solve: ADMM's retry from the other quadrotor start <-> none (point masses: none)
    setting, config, _ = ac.variant("R19 C", "second solve", _base("R19 C"))
    assert setting == "auto -> none" and config.retry_start() is None
    assert ac.variant("R19 B", "second solve", B) is None
    # the paper's schedule is a bundle; the baseline's dual test still holds after it
    setting, config, _ = ac.variant("doorway", "RAL20 paper schedule", door)
    assert setting == "ral20_paper_stop.toml" and config.solver["dual_tolerance"] == 1e-3
    assert config.solver["penalty_scaling"] == 2.0 and config.solver["presolve_cost"] == "load"


def test_quick_rows(quick):
    rows, joints = quick
    assert [(r["problem"], r["lever"]) for r in rows] == [
        ("R19 B", "defaults"),
        ("R19 B", "penalty hold"),
        ("R19 B", "Newton-row penalty"),
    ]
    assert [r["setting"] for r in rows] == ["as shipped", "50 -> 0", "0.1 -> 1"]
    (joint,) = joints
    best = joint["best"]
    assert math.isfinite(best) and best > 0 and joint["converged"]
    converged = [j["cost"] for j in (joint["default"], joint["warm"]) if j["converged"]]
    assert best == min(converged)
    for r in rows:
        assert set(COLUMNS) <= set(r), set(COLUMNS) - set(r)
        assert r["outer"] >= 1 and r["inner"] >= r["outer"]
        assert r["solve_ms"] > 0 and math.isfinite(r["cost"]) and r["cost"] > 0
        assert r["joint_best"] == best
        assert r["gap"] == pytest.approx((r["cost"] - best) / best, rel=1e-12, abs=1e-15)
        assert isinstance(r["flyable"], bool) and isinstance(r["stationary"], bool)
    base = rows[0]
    # the shipped R19 B: converged and flyable, near the joint optimum (ADMM reaches a local
    # optimum of its own: within a few per cent)
    assert base["status"] == "converged" and base["violation"] <= 1e-4 and base["flyable"]
    assert -0.05 < base["gap"] < 0.05
    # the table: a title naming the dual test, one line per row, gaps as printed
    text = ac.report(rows, joints)
    assert "dual_tolerance = 0.001" in text.splitlines()[0]
    assert text.count("\n| R19 B |") == len(rows) + 1  # the rows and the joint table's
    assert f"{100 * base['gap']:+.3f} %" in text


def test_quick_defaults_match_jaxadmm_solve(quick):
    """The script's compiled-once solve is jaxadmm.solve's."""
    import jaxadmm

    rows, _ = quick
    sol = jaxadmm.solve(_base("R19 B"), "admm")
    assert sol.outer_iterations == rows[0]["outer"]
    assert sol.cost == pytest.approx(rows[0]["cost"], rel=1e-9)
    assert int(sol.history["inner_iterations"].sum()) == rows[0]["inner"]


def test_every_point_to_point_team_from_3_to_15_is_a_problem():
    assert [ac.PROBLEMS[f"p2p L={L}"][1][("problem", "num_agents")] for L in range(3, 16)] == list(
        range(3, 16)
    )
    assert set(ac.TABLE) <= set(ac.PROBLEMS)
    assert _base("p2p L=7").problem["num_agents"] == 7
