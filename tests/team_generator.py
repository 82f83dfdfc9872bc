"""Teams that are in no shipped config: generated from a seed, for checking that the solvers'
defaults hold beyond the configs they were developed on.

Each team starts from a shipped config of its agent kind (configs/r19_3quad.toml for
quadrotors, configs/r19_3di_3d.toml for double integrators; its solver settings, costs and
horizon) and changes only problem, formation, load and agent keys: the number of agents
(2 to 8), the cable model, the integrator, the formation's radius, height and azimuth, the
goal (distance, heading, climb) and the masses. `generate(seed, count)` is deterministic;
`TEAMS` is the set the tests and `experiments/generated_teams.py` use.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

SEED = 2026
COUNT = 12
BASES = {"quadrotor": "r19_3quad", "double_integrator": "r19_3di_3d"}
INTEGRATORS = ("semi_implicit_euler", "rk3", "midpoint", "rk4")
# agents on the formation circle keep this distance (quadrotors: twice their body radius)
SPACING = {"quadrotor": 0.6, "double_integrator": 0.2}


class GeneratedTeam(NamedTuple):
    """name: a label; base: the shipped config it starts from (configs/BASE.toml); overrides:
    {(section, key): value}, the keys it changes (`jaxadmm.load_config`'s overrides)."""

    name: str
    base: str
    overrides: dict


def _team(rng, i: int, agent: str, b: int, cable_model: str, integrator: str) -> GeneratedTeam:
    # the circle must leave SPACING between neighbours: chord 2 r sin(pi / b)
    least = SPACING[agent] / (2.0 * math.sin(math.pi / b)) if b > 1 else 0.0
    radius = float(max(rng.uniform(0.6, 1.3), 1.05 * least))
    height = float(rng.uniform(0.8, 1.6))
    distance = float(rng.uniform(4.0, 12.0))
    heading = float(rng.uniform(-math.pi, math.pi))
    climb = float(rng.uniform(-0.5, 0.5))
    goal = [round(distance * math.cos(heading), 3), round(distance * math.sin(heading), 3)]
    agent_mass = float(rng.uniform(0.4, 0.8) if agent == "quadrotor" else rng.uniform(0.5, 1.5))
    overrides = {
        ("problem", "num_agents"): b,
        ("problem", "cable_model"): cable_model,
        ("problem", "integrator"): integrator,
        ("formation", "radius"): round(radius, 3),
        ("formation", "height"): round(height, 3),
        ("formation", "azimuth_offset"): round(float(rng.uniform(0.0, 2 * math.pi / b)), 3),
        ("formation", "load_goal"): [*goal, round(climb, 3)],
        ("load", "mass"): round(float(rng.uniform(0.3, 1.5)), 3),
        ("agent", "mass"): round(agent_mass, 3),
    }
    name = f"g{i:02d}-{agent[:4]}{b}-{cable_model}-{integrator}"
    return GeneratedTeam(name, BASES[agent], overrides)


def generate(seed: int = SEED, count: int = COUNT) -> list[GeneratedTeam]:
    """`count` teams from `seed`: agent kinds, cable models and integrators take turns (each
    kind meets each model, and with count ≥ 8 each integrator), the number of agents cycles
    through 2..8, everything else is drawn from the seeded generator."""
    rng = np.random.default_rng(seed)
    kinds = ("quadrotor", "double_integrator")
    models = ("force", "tension")
    teams = []
    for i in range(count):
        agent = kinds[i % 2]
        cable_model = models[(i // 2) % 2]
        integrator = INTEGRATORS[(i + i // 4) % len(INTEGRATORS)]
        b = 2 + (i * 3) % 7  # 2, 5, 8, 4, 7, 3, 6, ...
        teams.append(_team(rng, i, agent, b, cable_model, integrator))
    return teams


TEAMS = generate()
