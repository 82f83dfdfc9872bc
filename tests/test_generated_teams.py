"""The generated teams (tests/team_generator.py): the set covers what the convergence work
must hold on (2 to 8 agents, both agent kinds, both cable models, at least three
integrators, varied geometry, goals and masses), every one is a valid config, and the joint
solve plans a flyable optimum on a sample of them, checked by an independent NumPy
re-simulation."""

import numpy as np
import pytest
import reference_sim
from conftest import CONFIGS
from team_generator import COUNT, SEED, TEAMS, generate

import jaxadmm
from jaxadmm.app import results as io


def config_of(team):
    return jaxadmm.load_config(CONFIGS / f"{team.base}.toml", team.overrides)


def test_the_set_is_seeded_and_reproducible():
    assert len(TEAMS) == COUNT >= 12
    assert generate(SEED) == TEAMS
    assert generate(SEED + 1) != TEAMS
    assert len({t.name for t in TEAMS}) == len(TEAMS)


def test_the_set_covers_agents_models_integrators_and_geometry():
    configs = [config_of(t) for t in TEAMS]
    problem = lambda key: {c.problem[key] for c in configs}
    assert problem("num_agents") == set(range(2, 9))
    assert problem("agent") == {"quadrotor", "double_integrator"}
    assert problem("cable_model") == {"force", "tension"}
    assert len(problem("integrator")) >= 3
    # every agent kind meets both cable models
    kinds = {(c.problem["agent"], c.problem["cable_model"]) for c in configs}
    assert len(kinds) == 4
    spread = lambda values: np.ptp(np.asarray(values, float), axis=0)
    assert spread([c.formation["radius"] for c in configs]) > 0.3
    assert spread([c.formation["height"] for c in configs]) > 0.3
    goals = np.array([c.load_goal() for c in configs])
    assert np.all(spread(goals[:, :2]) > 10.0) and spread(goals[:, 2]) > 0.5  # every heading
    assert spread([c.load["mass"] for c in configs]) > 0.5
    assert spread([np.mean(c.agent["mass"]) for c in configs]) > 0.3
    # no generated team is a shipped config
    shipped = {
        (c.problem["num_agents"], c.problem["agent"], c.problem["cable_model"])
        + tuple(np.round(c.load_goal(), 3))
        for c in (jaxadmm.load_config(p) for p in sorted(CONFIGS.glob("*.toml")))
    }
    for c in configs:
        key = (c.problem["num_agents"], c.problem["agent"], c.problem["cable_model"])
        assert key + tuple(np.round(c.load_goal(), 3)) not in shipped


# a sample the CPU-only CI can afford: each agent kind with each cable model once
SAMPLE = ["g00", "g03", "g05", "g10"]


@pytest.mark.parametrize("prefix", SAMPLE)
def test_joint_solve_plans_a_flyable_optimum(prefix, tmp_path):
    (team,) = [t for t in TEAMS if t.name.startswith(prefix)]
    config = config_of(team)
    sol = jaxadmm.solve(config, "joint")
    assert sol.converged, (team.name, sol.status)
    arrays, summary = io.load_result(jaxadmm.save(sol, tmp_path / "run", figures=False))
    assert summary["cables"]["realizable"], summary["cables"]
    # an independent re-simulation of the exported controls (NumPy, from the equations)
    sim = reference_sim.resimulate(arrays, summary["model"])
    assert sim["max_state_error"] < 1e-6
    assert sim["cable_length_error"].max() < 1e-3
    np.testing.assert_allclose(arrays["load_states"][-1, :3], config.load_goal(), atol=0.05)
