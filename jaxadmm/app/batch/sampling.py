"""Sampling a batch: formations drawn from the `[batch]` ranges of a config, and one validated
config per drawn problem.

The `[batch]` section gives uniform ranges [low, high] of `radius`, `height` (or
`cable_length`, and then the height is sqrt(length² − radius²)), `azimuth_offset`, the load's
horizontal goal displacement `goal_distance` and `goal_heading` (radians from +x; the vertical
part of the config's goal displacement is kept), `load_mass` and `agent_mass` (one mass for all
agents of a problem). A parameter without a range keeps the config's value. Every draw comes
from one (num, 8) table of U[0, 1) numbers of `numpy.random.default_rng(seed)`, one column per
parameter: problem i is the same whatever `num` is and whichever other ranges are given.
"""

from __future__ import annotations

import math

import numpy as np

from jaxadmm.app.config import BATCH_RANGES, Config, ConfigError


def _base_goal(config: Config):
    """(load start (d,), load goal (d,)) of the config before sampling."""
    return config.load_start(), config.load_goal()


def sample_formations(config: Config, num: int, seed: int | None = None) -> dict:
    """Sample `num` formations from the `[batch]` ranges of config. -> dict of NumPy arrays.

    Keys (each with a leading axis num): radius, height, azimuth_offset, goal_distance,
    load_mass, agent_mass (num,) — agent_mass is (num, b) when the config gives one mass per
    agent and no range — load_start, load_goal (num, d); in 3-D also cable_length and
    goal_heading (num,). seed None: config.batch["seed"].
    """
    if not isinstance(num, (int, np.integer)) or isinstance(num, bool) or num < 1:
        raise ConfigError(f"{config.source}: --num: must be a positive integer, got {num!r}")
    bt, fm, d = config.batch, config.formation, config.problem["dim"]
    seed = bt["seed"] if seed is None else seed
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"{config.source}: batch.seed: must be an integer >= 0, got {seed!r}")
    u = np.random.default_rng(int(seed)).uniform(size=(int(num), len(BATCH_RANGES)))
    col = {k: u[:, j] for j, k in enumerate(BATCH_RANGES)}

    def draw(key, fixed):
        r = bt[key]
        if r is None:
            return np.broadcast_to(np.asarray(fixed, float), (num,) + np.shape(fixed)).copy()
        return r[0] + col[key] * (r[1] - r[0])

    start, goal = _base_goal(config)
    delta = goal - start
    out = {
        "radius": draw("radius", fm["radius"]),
        "azimuth_offset": draw("azimuth_offset", fm["azimuth_offset"]),
    }
    if bt["cable_length"] is not None:
        out["cable_length"] = draw("cable_length", 0.0)
        out["height"] = np.sqrt(out["cable_length"] ** 2 - out["radius"] ** 2)
    else:
        out["height"] = draw("height", fm["height"])
        if d == 3:
            out["cable_length"] = np.hypot(out["radius"], out["height"])
    if d == 3:
        out["goal_distance"] = draw("goal_distance", math.hypot(delta[0], delta[1]))
        out["goal_heading"] = draw("goal_heading", math.atan2(delta[1], delta[0]))
        disp = np.stack(
            [
                out["goal_distance"] * np.cos(out["goal_heading"]),
                out["goal_distance"] * np.sin(out["goal_heading"]),
                np.full(num, delta[2]),
            ],
            axis=1,
        )
    else:
        out["goal_distance"] = draw("goal_distance", delta[0])
        disp = np.stack([out["goal_distance"], np.full(num, delta[1])], axis=1)
    out["load_start"] = np.tile(start, (num, 1))
    out["load_goal"] = start + disp
    out["load_mass"] = draw("load_mass", config.load["mass"])
    out["agent_mass"] = draw("agent_mass", config.agent["mass"])
    return out


def problem_configs(config: Config, samples: dict) -> list[Config]:
    """One validated config per sample (ConfigError names the problem that is invalid)."""
    num = samples["radius"].shape[0]
    out = []
    for i in range(num):
        formation = {
            "radius": float(samples["radius"][i]),
            "height": float(samples["height"][i]),
            "azimuth_offset": float(samples["azimuth_offset"][i]),
            "cable_length": None,  # from radius and height
            "load_start": samples["load_start"][i].tolist(),
            "load_goal": samples["load_goal"][i].tolist(),
        }
        mass = samples["agent_mass"][i]
        try:
            out.append(
                config.replace(
                    formation=formation,
                    load={"mass": float(samples["load_mass"][i])},
                    agent={"mass": mass.tolist() if mass.ndim else float(mass)},
                )
            )
        except ConfigError as e:
            raise ConfigError(f"{e} (sampled problem {i})") from None
    return out
