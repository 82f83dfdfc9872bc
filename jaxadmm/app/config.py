"""Problem configuration: TOML files, validated before anything is compiled.

`load_config(path, overrides, overlays)` reads a TOML file (or the built-in default), layers
the overlays on it in order (partial configs: TOML files with only some sections and keys,
such as configs/overlays/*.toml), then the `section.key=value` overrides, checks every field
against `SCHEMA` and returns a `Config` (which records the overlays it was built with).
Every problem is reported as one `ConfigError` (a ValueError) line: "FILE: section.key: reason",
FILE being the overlay that gave a bad key or value.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import pathlib
import re
import tomllib
from collections.abc import Mapping
from importlib import resources
from types import MappingProxyType
from typing import Any

import numpy as np

from jaxadmm.core.costs import error_dim
from jaxadmm.core.integrators import INTEGRATORS
from jaxadmm.models import CABLE_MODELS, Body, Quadrotor, double_integrator
from jaxadmm.models import load as load_body
from jaxadmm.models.body_problem import BodyProblem
from jaxadmm.team.plant import PLANTS
from jaxadmm.team.presolve import AGENT_STARTS

AGENTS = ("quadrotor", "double_integrator")
METHODS = ("admm", "admm-parallel", "joint", "rounds")
GUESSES = ("static", "hover", "constant", "uniform", "trim")
FORMATION_PRESETS = ("ral20",)
PENALTY_SCHEDULES = ("geometric", "adaptive")
COORDINATIONS = ("auto", "none", "sensitivity")
PRESOLVE_COSTS = ("load", "team")
BATCH_SCHEDULERS = ("auto", "chunks", "refill", "resident", "loop")
MPC_HORIZONS = ("fixed", "shrinking")
MPC_REPLANS = ("tolerance", "budget")
DEFAULT_CONFIG = "r19_3quad"
QUADROTOR_BODY_RADIUS = 0.275  # m: arm length plus a propeller radius, for formation spacing
DEFAULT_GOAL_DISTANCE = 10.0  # m along +x from the load's start: the default formation.load_goal
# ADMM's iLQR caps per subproblem where solver.inner_max_iterations is 0 (automatic): inexact
# inner solves for the plain coordination, solved subproblems for the sensitivity coordination
# (its first-order term is the sensitivity of a solved load problem), and the first outer
# iteration's cap where solver.inner_first_max_iterations is 0 too
INNER_CAP_PLAIN = 5
INNER_CAP_SENSITIVITY = 100
INNER_CAP_FIRST = 100
# the first knot's coupling-row penalty relative to the second knot's where
# solver.first_knot_penalty_ratio is 0 (automatic): stiffer on the force model, whose first
# knot's Newton, alignment and pull rows carry ADMM's slowest mode; uniform on the tension model
FIRST_KNOT_RATIO_FORCE = 10.0
# the Newton rows' initial penalty relative to penalty_initial where
# solver.newton_penalty_ratio is 0 (automatic): on the force model the cable forces of the two
# blocks must meet closely enough during the hold for long manoeuvres; on the tension model
# the softer ratio keeps the held iterations in the better basin
NEWTON_RATIO_FORCE = 0.1
NEWTON_RATIO_TENSION = 0.03
# the cable-distance rows' initial penalty relative to penalty_initial where
# solver.distance_penalty_ratio is 0 (automatic): stiffer on the force model, where at the held
# penalties an agent can otherwise sit on the load (a collapsed cable zeroes the direction
# rows) and the hold converges more slowly; uniform on the tension model, which it slows
DISTANCE_RATIO_FORCE = 5.0
# the terminal goal rows' initial penalty relative to penalty_initial where
# solver.goal_penalty_ratio is 0 (automatic): near-hard from the start on the force model, where
# goals held soft let the bodies end apart and their multipliers then fight the coupling;
# uniform on the tension model, where it is mixed
GOAL_RATIO_FORCE = 3000.0


class ConfigError(ValueError):
    """A configuration that cannot be solved; the message names the file, field and reason."""


@dataclasses.dataclass(frozen=True)
class Field:
    """kind: 'int' | 'float' | 'bool' | 'str' | 'vector' | 'weight' (scalar or list) | 'rows'
    (a list of lists of `width` numbers); choices: allowed strings; low/high: bounds; strict:
    exclusive low bound; optional: may be absent (None); required: must be given (the default
    is only documentation)."""

    kind: str
    default: Any = None
    choices: tuple = ()
    low: float | None = None
    high: float | None = None
    strict: bool = False
    optional: bool = False
    required: bool = False
    doc: str = ""
    width: int = 0


F = Field
POS = dict(low=0.0, strict=True)
NONNEG = dict(low=0.0)

SCHEMA: dict[str, dict[str, Field]] = {
    "problem": {
        "agent": F("str", "quadrotor", choices=AGENTS, required=True, doc="agent model"),
        "dim": F(
            "int", 3, choices=(2, 3), required=True, doc="spatial dimension (quadrotors need 3)"
        ),
        "num_agents": F("int", 3, low=1, high=64, required=True, doc="b"),
        "cable_model": F("str", "force", choices=CABLE_MODELS),
        "cable_direction": F(
            "str",
            "along",
            choices=("along", "free"),
            doc="force model: 'along' adds the cable-direction rows (each cable force acts "
            "along its cable; with the taut-cable rows it pulls: a flyable plan); 'free' is "
            "R19's relaxation (free force vectors: plans may push or pull sideways, not flyable)",
        ),
        "integrator": F("str", "rk3", choices=INTEGRATORS),
        "horizon": F("float", 5.0, **POS, doc="tf in seconds"),
        "knots": F("int", 15, low=2, high=2001, doc="N, dt = horizon/(N-1)"),
        "report_compat": F("bool", False, doc="reproduce the R19 code's two model defects"),
        "attitude_error": F("bool", False, doc="quaternion error vec(q_ref⁻¹ q) in agent costs"),
        "terminal_goal": F("bool", False, doc="x_N = x_goal for every body"),
        "load_terminal_goal": F("bool", False, doc="x_N = x_goal for the load only (RAL20)"),
        "hover_reference": F(
            "bool",
            False,
            doc="control references u_ref = the hover trim; quadrotors start "
            "and end at the trim attitude (RAL20)",
        ),
        "dtype": F("str", "float64", choices=("float64", "float32")),
    },
    "formation": {
        "preset": F(
            "str",
            None,
            optional=True,
            choices=FORMATION_PRESETS,
            doc="'ral20': radius 1.2 m and cables 1.55 m for up to 6 agents, 3.0 m and "
            "3.875 m beyond; fills radius, height, cable_length, azimuth_offset "
            "that are not given",
        ),
        "radius": F("float", 0.9428090415820634, **NONNEG),
        "height": F("float", 4.0 / 3.0, **POS),
        "azimuth_offset": F("float", 0.0, doc="radians"),
        "cable_length": F(
            "weight",
            None,
            optional=True,
            **POS,
            doc="scalar or one per agent; default sqrt(radius² + height²)",
        ),
        "load_start": F("vector", None, optional=True, doc="default the origin"),
        "load_goal": F(
            "vector",
            None,
            optional=True,
            doc=f"default +{DEFAULT_GOAL_DISTANCE:g} m in x",
        ),
        "min_separation": F(
            "float",
            None,
            optional=True,
            **NONNEG,
            doc="least distance between agents in the formation; default "
            "2 × 0.275 m (quadrotor body radius) for quadrotors, 0 for "
            "point masses",
        ),
    },
    "load": {
        "mass": F("float", 1.0, **POS),
        "Q": F("weight", 0.01, **NONNEG),
        "R": F("weight", 1e-5, **NONNEG),
        "Qf": F("weight", 1e4, **NONNEG),
        "radius": F("float", 0.2, **NONNEG, doc="body radius for obstacles"),
    },
    "agent": {
        "mass": F("weight", 0.5, **POS, doc="scalar or one per agent"),
        "Q": F("weight", 0.01, **NONNEG),
        "R": F("weight", 1e-4, **NONNEG),
        "Qf": F("weight", 1e3, **NONNEG),
        "inertia": F("vector", [0.0023, 0.0023, 0.004], **POS),
        "arm_length": F("float", 0.175, **POS),
        "km": F("float", 0.0245, **POS),
        "radius": F("float", 0.275, **NONNEG, doc="body radius for obstacles"),
    },
    "solver": {
        "method": F("str", "admm", choices=METHODS),
        "max_outer_iterations": F("int", 300, low=1, high=100000),
        "constraint_tolerance": F("float", 1e-4, **POS, doc="max |c| to stop"),
        "dual_tolerance": F("float", 1e-3, **POS, doc="ADMM dual residual to stop (relative)"),
        "optimality_tolerance": F(
            "float",
            1e-4,
            **POS,
            doc="the plan's certificate: relative stationarity with least-squares multipliers "
            "(reported, not a stop test)",
        ),
        "penalty_initial": F("float", 1e-2, **POS),
        "penalty_scaling": F("float", 1.1, low=1.0),
        "penalty_max": F("float", 1000.0, **POS),
        "penalty_schedule": F("str", "geometric", choices=PENALTY_SCHEDULES),
        "penalty_hold_iterations": F(
            "int",
            50,
            low=0,
            high=100000,
            doc="ADMM: outer iterations at the initial penalties before the schedule starts",
        ),
        "newton_penalty_ratio": F(
            "float",
            0.0,
            low=0.0,
            doc="ADMM: initial penalty of the force (or tension) equality rows relative to "
            f"penalty_initial (0: automatic, {NEWTON_RATIO_FORCE:g} on the force model, "
            f"{NEWTON_RATIO_TENSION:g} on the tension model)",
        ),
        "distance_penalty_ratio": F(
            "float",
            0.0,
            low=0.0,
            doc="ADMM: initial penalty of the cable-distance rows (every stage knot's and the "
            f"terminal one) relative to penalty_initial (0: automatic, {DISTANCE_RATIO_FORCE:g} "
            "on the force model, 1 on the tension model)",
        ),
        "goal_penalty_ratio": F(
            "float",
            0.0,
            low=0.0,
            doc="ADMM: initial penalty of the bodies' terminal goal rows (terminal_goal, "
            f"load_terminal_goal) relative to penalty_initial (0: automatic, {GOAL_RATIO_FORCE:g} "
            "on the force model, 1 on the tension model)",
        ),
        "first_knot_penalty_ratio": F(
            "float",
            0.0,
            low=0.0,
            doc="ADMM: from the second outer iteration on, the penalty of the first knot's "
            "coupling rows relative to the second knot's (0: automatic, "
            f"{FIRST_KNOT_RATIO_FORCE:g} on the force model, 1 on the tension model)",
        ),
        "inner_max_iterations": F(
            "int",
            0,
            low=0,
            high=100000,
            doc=f"ADMM: iLQR cap per subproblem and outer iteration (0: automatic, "
            f"{INNER_CAP_PLAIN} with the coordination 'none', {INNER_CAP_SENSITIVITY} with "
            f"'sensitivity')",
        ),
        "inner_first_max_iterations": F(
            "int",
            0,
            low=0,
            high=100000,
            doc=f"ADMM: cap of the first outer iteration (0: inner_max_iterations, or "
            f"{INNER_CAP_FIRST} where that is automatic)",
        ),
        "inner_cost_tolerance": F("float", 1e-6, **POS),
        "initial_guess": F("str", "static", choices=GUESSES),
        "initial_control": F("float", 0.0, doc="value of every control for 'constant'"),
        "seed": F("int", 0, low=0, doc="seed of the 'uniform' guess"),
        "store_iterates": F("bool", False, doc="keep every outer iterate (viewer)"),
        "position_copies": F(
            "bool",
            False,
            doc="tension-model ADMM: each body optimises copies of the other "
            "cable ends' positions, tied by coupling constraints",
        ),
        "coordination": F(
            "str",
            "auto",
            choices=COORDINATIONS,
            doc="ADMM: 'sensitivity' gives each agent the first-order sensitivity of the "
            "load's objective to its position (tension model without position copies, method "
            "'admm'); 'none': plain ADMM; 'auto': 'sensitivity' where it applies",
        ),
        "sensitivity_weight": F(
            "float",
            0.3,
            **POS,
            doc="coordination 'sensitivity': proximal weight at the initial penalty (it "
            "grows with the largest penalty)",
        ),
        "sensitivity_penalty_initial": F(
            "float",
            3e-3,
            **POS,
            doc="coordination 'sensitivity': the initial penalty, in place of penalty_initial "
            "(the Newton rows at newton_penalty_ratio of it)",
        ),
        "sensitivity_start": F(
            "int",
            40,
            low=0,
            high=100000,
            doc="coordination 'sensitivity': outer iterations before the agents get the "
            "load's sensitivity (the proximal terms act from the first)",
        ),
        "sensitivity_penalty_scaling": F(
            "float",
            1.05,
            low=1.0,
            doc="coordination 'sensitivity': the geometric penalty growth, in place of "
            "penalty_scaling",
        ),
        "sensitivity_fallback": F(
            "float",
            100.0,
            low=1.0,
            doc="coordination 'sensitivity': when max |c| exceeds this many times its lowest "
            "value, ADMM goes back to its iterate at sensitivity_start and on without the "
            "coordination (summary.json: coordination_fallback)",
        ),
        "anderson_memory": F(
            "int",
            0,
            low=0,
            high=50,
            doc="ADMM: memory of the safeguarded Anderson acceleration of the outer iteration "
            "(0: off); it applies where the coordination is 'none' (the sensitivity "
            "coordination runs without it)",
        ),
        "anderson_start": F(
            "int",
            20,
            low=0,
            high=100000,
            doc="ADMM: the first outer iteration whose successor starts from an extrapolated "
            "point (with anderson_memory > 0)",
        ),
        "anderson_guard": F(
            "float",
            1.5,
            low=1.0,
            doc="ADMM: an extrapolated point is kept when the outer iteration from it ends with "
            "a fixed-point residual and max |c| at most this many times those of the plain "
            "iterate before it; otherwise ADMM goes back to that iterate",
        ),
        "max_rounds": F(
            "int",
            3,
            low=1,
            high=1000,
            doc="method 'rounds' (RAL20's variant): communication rounds",
        ),
        "presolve": F(
            "bool",
            True,
            doc="ADMM starts from the load solved alone, the agents "
            "carried around it in formation (RAL20)",
        ),
        "presolve_agents": F(
            "str",
            "auto",
            choices=("auto", *AGENT_STARTS),
            doc="the quadrotor agents' start after the presolve: 'rollout' (level thrust "
            "carrying the weights: the cables' pull drags the agents back while the load "
            "moves on), 'tracking' "
            "(controls that follow the carried formation, from an iLQR tracking solve) or "
            "'auto' (tracking on the force model, rollout on the tension model)",
        ),
        "retry_start": F(
            "str",
            "auto",
            choices=("auto", "none", *AGENT_STARTS),
            doc="ADMM (methods admm and admm-parallel, single solves and batches; not the "
            "closed loop's replans): when a "
            "solve ends without converging, solve the problem once more from this quadrotor "
            "start (presolve_agents' values) and keep the better plan: a converged one, else "
            "one that passes the primal test (the cheaper of two), else the lower max |c| "
            "(summary.json: retry); 'none': no second solve; 'auto': "
            "the start the first solve did not use (a quadrotor team with the presolve only)",
        ),
        "presolve_cost": F(
            "str",
            "team",
            choices=PRESOLVE_COSTS,
            doc="whose costs the presolve minimises: 'load' (the load's own) or "
            "'team' (the load's and the carried agents')",
        ),
        "agent_devices": F(
            "int",
            1,
            low=1,
            high=4096,
            doc="ADMM single solves: the devices the agents' subproblems are spread over "
            "(num_agents/agent_devices agents each; num_agents must be a multiple); the joint "
            "and rounds methods use one",
        ),
        "joint_penalty_initial": F("float", 1.0, **POS, doc="joint AL-iLQR: first penalty"),
        "joint_penalty_scaling": F("float", 10.0, low=1.0, doc="joint AL-iLQR: growth"),
        "joint_penalty_max": F("float", 1e8, **POS, doc="joint AL-iLQR: largest penalty"),
        "joint_inner_max_iterations": F("int", 200, low=1, high=100000),
        "joint_inner_cost_tolerance": F("float", 1e-6, **POS),
        "joint_constraint_tolerance": F("float", 1e-6, **POS),
    },
    # local constraints of every body (jaxadmm.team.environment); an absent key: no such constraint
    "limits": {
        "thrust_min": F(
            "float",
            None,
            optional=True,
            doc="N, each rotor (each actuation component of a double integrator)",
        ),
        "thrust_max": F("float", None, optional=True, doc="N, each rotor"),
        "floor": F("float", None, optional=True, doc="z ≥ floor for every body (m)"),
        "ceiling": F("float", None, optional=True, doc="z ≤ ceiling for every body (m)"),
        "separation": F(
            "float", None, optional=True, **POS, doc="least horizontal distance between agents (m)"
        ),
        "taut_cables": F(
            "bool",
            None,
            optional=True,
            doc="cables only pull: every tension ≥ tension_min (tension model; force model with "
            "cable_direction 'along': the pull f·e along each cable). Absent: on, except under "
            "the relaxation cable_direction = 'free', which has no tensions",
        ),
        "tension_min": F(
            "float",
            0.0,
            **NONNEG,
            doc="N, the least tension of a taut cable (a cable cannot push: not below 0)",
        ),
    },
    "obstacles": {
        "vertical": F(
            "rows", None, optional=True, width=3, doc="vertical cylinders [[x, y, radius], ...]"
        ),
        "horizontal": F(
            "rows",
            None,
            optional=True,
            width=3,
            doc="horizontal cylinders along y [[x, z, radius], ...]",
        ),
        "inflation_scale": F(
            "float", 1.0, **NONNEG, doc="clearance = radius + scale·(body radius) + margin"
        ),
        "inflation_margin": F("float", 0.0, **NONNEG, doc="m"),
    },
    # a waypoint cost ½·weight·‖r − r̂‖² on every body's position at one knot (RAL20's fan)
    "waypoint": {
        "knot": F("int", None, optional=True, low=1, doc="1-based knot"),
        "weight": F("float", 10.0, **NONNEG),
        "load": F("vector", None, optional=True, doc="load position at the knot"),
        "agents": F(
            "rows", None, optional=True, width=3, doc="one position per agent [[x, y, z], ...]"
        ),
    },
    # `jaxadmm batch`: uniform ranges [low, high] of the sampled formation parameters; an
    # absent range keeps the config's own value for every problem (see jaxadmm.app.batch)
    "batch": {
        "radius": F("vector", None, optional=True, **NONNEG, doc="[low, high] m"),
        "height": F(
            "vector", None, optional=True, **POS, doc="[low, high] m (not with cable_length)"
        ),
        "azimuth_offset": F("vector", None, optional=True, doc="[low, high] radians"),
        "cable_length": F(
            "vector",
            None,
            optional=True,
            **POS,
            doc="[low, high] m; the height follows as sqrt(length² − radius²); "
            "default: the length from radius and height",
        ),
        "goal_distance": F(
            "vector",
            None,
            optional=True,
            **NONNEG,
            doc="[low, high] m, horizontal load displacement start -> goal",
        ),
        "goal_heading": F(
            "vector", None, optional=True, doc="[low, high] radians from +x (3-D only)"
        ),
        "load_mass": F("vector", None, optional=True, **POS, doc="[low, high] kg"),
        "agent_mass": F(
            "vector",
            None,
            optional=True,
            **POS,
            doc="[low, high] kg, one mass for all agents of a problem",
        ),
        "seed": F("int", 0, low=0, high=2**63 - 1, doc="seed of the sampler"),
        "chunk_size": F(
            "int",
            64,
            low=1,
            high=100000,
            doc="lanes: problems solved at once (one shape; pads repeat a problem)",
        ),
        "scheduler": F(
            "str",
            "auto",
            choices=BATCH_SCHEDULERS,
            doc="'auto': 'loop' on one CPU device of one process, 'chunks' otherwise; "
            "'chunks': each chunk of lanes runs until its slowest problem "
            "stops; 'refill': a lane whose problem stopped takes the next one; "
            "'resident': the same refill inside one compiled program (the host out of the "
            "loop); 'loop': single solves, `threads` at a time (one device)",
        ),
        "refill_every": F(
            "int",
            4,
            low=1,
            high=100000,
            doc="'refill': outer iterations per compiled call between refills",
        ),
        "threads": F(
            "int",
            0,
            low=0,
            high=1024,
            doc="'loop': host threads solving at once (0: one per CPU core)",
        ),
    },
}
SCHEMA["mpc"] = {  # `jaxadmm mpc`: receding-horizon replanning in closed loop (jaxadmm.app.mpc)
    "steps": F(
        "int",
        None,
        optional=True,
        low=1,
        high=100000,
        doc="control periods at most (default: the problem's horizon, twice it with a fixed "
        "horizon); the loop stops earlier when the load is at its goal",
    ),
    "period": F(
        "float",
        None,
        optional=True,
        **POS,
        doc="seconds between replans, a whole number of knots (default problem.horizon/"
        "(knots − 1)); the first controls of each plan over the period are flown",
    ),
    "horizon": F(
        "str",
        "shrinking",
        choices=MPC_HORIZONS,
        doc="'shrinking': the plans end at the problem's end (one program per plan length); "
        "'fixed': every plan spans horizon_knots knots (past the problem's end the goal and "
        "control references are held)",
    ),
    "horizon_knots": F(
        "int",
        None,
        optional=True,
        low=2,
        high=2001,
        doc="knots of each plan with a fixed horizon (default and at most problem.knots)",
    ),
    "min_horizon_knots": F(
        "int",
        2,
        low=2,
        high=2001,
        doc="shrinking horizon: the plans never have fewer knots (near the problem's end they "
        "reach past it, the goal held there); 2: a plain shrinking horizon",
    ),
    "replan": F(
        "str",
        "tolerance",
        choices=MPC_REPLANS,
        doc="'tolerance': each replan runs to the stop tests, at most outer_iterations; "
        "'budget': each replan runs exactly outer_iterations outer iterations (status "
        "converged only if the stop tests passed on the way)",
    ),
    "outer_iterations": F(
        "int", 50, low=1, high=100000, doc="ADMM outer iterations of a warm replan: cap or budget"
    ),
    "warm_start": F(
        "bool",
        True,
        doc="replans start from the previous plan and its multipliers and penalties, "
        "shifted by the period (false: every replan starts cold, as the first one does)",
    ),
    "warm_penalty_scale": F(
        "float",
        0.01,
        **POS,
        high=1.0,
        doc="a warm replan starts from the previous plan's penalties times this (at least "
        "a cold start's initial penalties) and grows them by warm_penalty_scaling per outer "
        "iteration",
    ),
    "warm_penalty_scaling": F(
        "float",
        1.2,
        low=1.0,
        high=10.0,
        doc="a warm replan's penalty growth per outer iteration (no hold; a cold start grows "
        "by solver.penalty_scaling after its hold)",
    ),
    "goal_tolerance": F(
        "float", 0.05, **POS, doc="m: the loop stops when the flown load is this close to its goal"
    ),
    "plant": F(
        "str",
        "rigid",
        choices=PLANTS,
        doc="'rigid': rigid cables that only pull, their tensions from the motion (the agents "
        "fly their actuation only); 'model': the planner's own model, every planned control "
        "applied, cable inputs included",
    ),
    "plant_integrator": F("str", "rk4", choices=INTEGRATORS, doc="the plant's integrator"),
    "substeps": F("int", 10, low=1, high=1000, doc="plant steps per knot interval"),
    "cable_stabilization": F(
        "float", 20.0, **POS, doc="1/s: the rigid plant's correction rate of the cable lengths"
    ),
    "wind": F("vector", None, optional=True, doc="N: mean wind force on every body (dim)"),
    "gust_std": F("float", 0.0, **NONNEG, doc="N: standard deviation of the gusts"),
    "gust_time_constant": F(
        "float", 2.0, **POS, doc="s: correlation time of the gusts (Ornstein-Uhlenbeck)"
    ),
    "load_mass_error": F(
        "float", 0.0, low=-0.9, high=10.0, doc="the flown load weighs (1 + e)·load.mass"
    ),
    "cable_length_error": F(
        "float", 0.0, low=-1.0, high=10.0, doc="m added to every flown cable's length"
    ),
    "position_noise": F("float", 0.0, **NONNEG, doc="m: std of the measured positions"),
    "velocity_noise": F("float", 0.0, **NONNEG, doc="m/s: std of the measured velocities"),
    "seed": F("int", 0, low=0, high=2**63 - 1, doc="seed of the gusts and the noise"),
}
BATCH_RANGES = (
    "radius",
    "height",
    "azimuth_offset",
    "cable_length",
    "goal_distance",
    "goal_heading",
    "load_mass",
    "agent_mass",
)


@dataclasses.dataclass(frozen=True)
class Config:
    """A validated configuration. Sections are read-only mappings: config.problem["knots"].

    name: the config file's stem; source: the config file (or "<built-in NAME>");
    overlays: the overlays layered on it, in the order applied (their file paths as given,
    "<overlay I>" for one given as a dict), for summaries and provenance.
    """

    name: str
    source: str
    problem: MappingProxyType
    formation: MappingProxyType
    load: MappingProxyType
    agent: MappingProxyType
    solver: MappingProxyType
    limits: MappingProxyType
    obstacles: MappingProxyType
    waypoint: MappingProxyType
    batch: MappingProxyType
    mpc: MappingProxyType
    overlays: tuple[str, ...] = ()

    @property
    def dt(self) -> float:
        return self.problem["horizon"] / (self.problem["knots"] - 1)

    def load_start(self) -> np.ndarray:
        """The load's start position (d,): formation.load_start, or the origin."""
        start = self.formation["load_start"]
        return np.zeros(self.problem["dim"]) if start is None else np.array(start, float)

    def load_goal(self, start=None) -> np.ndarray:
        """The load's goal position (d,): formation.load_goal, or DEFAULT_GOAL_DISTANCE (10 m)
        along +x from `start` (default `load_start()`)."""
        goal = self.formation["load_goal"]
        if goal is not None:
            return np.array(goal, float)
        d = self.problem["dim"]
        start = self.load_start() if start is None else np.asarray(start, float)
        return start + np.eye(d)[0] * DEFAULT_GOAL_DISTANCE

    def clearance(self, body: str) -> float:
        """How far the body ("agent" or "load") keeps its centre off an obstacle's surface:
        obstacles.inflation_scale × its radius + obstacles.inflation_margin."""
        ob = self.obstacles
        return ob["inflation_scale"] * getattr(self, body)["radius"] + ob["inflation_margin"]

    @property
    def relaxed_cables(self) -> bool:
        """Whether the plan uses R19's relaxation (force model, cable_direction "free"): free
        cable-force vectors that may push or pull sideways, not flyable."""
        p = self.problem
        return p["cable_model"] == "force" and p["cable_direction"] == "free"

    @property
    def admm_method(self) -> str:
        """The ADMM method of a solve that needs one (a closed loop's replans, the ADMM
        settings of a joint config): "admm-parallel" where solver.method is, else "admm"."""
        return "admm-parallel" if self.solver["method"] == "admm-parallel" else "admm"

    def inner_caps(self, method: str) -> tuple[int, int]:
        """ADMM's iLQR caps per subproblem (every outer iteration, the first one) for `method`:
        solver.inner_max_iterations, where 0 is INNER_CAP_PLAIN with the coordination "none"
        and INNER_CAP_SENSITIVITY with "sensitivity" (`coordination`); and
        solver.inner_first_max_iterations, where 0 is that cap, or INNER_CAP_FIRST where the
        cap is automatic."""
        s = self.solver
        cap, first = s["inner_max_iterations"], s["inner_first_max_iterations"]
        if cap == 0:
            sensitivity = self.coordination(method) == "sensitivity"
            cap = INNER_CAP_SENSITIVITY if sensitivity else INNER_CAP_PLAIN
            return cap, first or max(cap, INNER_CAP_FIRST)
        return cap, first or cap

    def _by_cable_model(self, key: str, automatic, force, tension):
        """solver.<key>, where the value `automatic` stands for `force` on the force model and
        `tension` on the tension model."""
        value = self.solver[key]
        if value != automatic:
            return value
        return force if self.problem["cable_model"] == "force" else tension

    def newton_ratio(self) -> float:
        """ADMM's initial penalty ratio of the Newton rows (`admm.initial_penalties`):
        solver.newton_penalty_ratio, where 0 is NEWTON_RATIO_FORCE on the force model and
        NEWTON_RATIO_TENSION on the tension model."""
        return self._by_cable_model(
            "newton_penalty_ratio", 0.0, NEWTON_RATIO_FORCE, NEWTON_RATIO_TENSION
        )

    def distance_ratio(self) -> float:
        """ADMM's initial penalty ratio of the cable-distance rows (`admm.initial_penalties`):
        solver.distance_penalty_ratio, where 0 is DISTANCE_RATIO_FORCE on the force model and
        1 on the tension model."""
        return self._by_cable_model("distance_penalty_ratio", 0.0, DISTANCE_RATIO_FORCE, 1.0)

    def goal_ratio(self) -> float:
        """ADMM's initial penalty ratio of the terminal goal rows (`admm.initial_penalties`):
        solver.goal_penalty_ratio, where 0 is GOAL_RATIO_FORCE on the force model and 1 on the
        tension model."""
        return self._by_cable_model("goal_penalty_ratio", 0.0, GOAL_RATIO_FORCE, 1.0)

    def first_knot_ratio(self) -> float:
        """ADMM's penalty ratio of the first knot's coupling rows (`admm.first_knot_profile`):
        solver.first_knot_penalty_ratio, where 0 is FIRST_KNOT_RATIO_FORCE on the force model
        and 1 on the tension model."""
        return self._by_cable_model("first_knot_penalty_ratio", 0.0, FIRST_KNOT_RATIO_FORCE, 1.0)

    def agent_start(self) -> str:
        """The quadrotor agents' start after the presolve (`presolve.presolve_load`'s
        agent_start): solver.presolve_agents, where "auto" is "tracking" on the force model and
        "rollout" on the tension model."""
        auto = AUTO_AGENT_START
        return self._by_cable_model("presolve_agents", "auto", auto["force"], auto["tension"])

    def retry_start(self) -> str | None:
        """The quadrotor start of ADMM's second solve after one that did not converge, or None
        for no second solve: solver.retry_start, where "auto" is the start the first solve did
        not use (`agent_start`); always None without the presolve or with point-mass agents
        (both starts are the same)."""
        if not self.solver["presolve"] or self.problem["agent"] != "quadrotor":
            return None
        value = self.solver["retry_start"]
        if value == "auto":
            return {"tracking": "rollout", "rollout": "tracking"}[self.agent_start()]
        return None if value == "none" else value

    def coordination(self, method: str) -> str:
        """The ADMM coordination `method` runs with: solver.coordination, where "auto" is
        "sensitivity" for method "admm" on the tension model without position copies, else
        "none"; "none" for every other method."""
        s, p = self.solver, self.problem
        if method == "admm-parallel" and s["coordination"] == "sensitivity":
            raise ConfigError(
                f"{self.source}: solver.coordination: 'sensitivity' needs method 'admm' "
                f"(the load first), got {method!r}"
            )
        if method != "admm":
            return "none"
        if s["coordination"] != "auto":
            return s["coordination"]
        return "sensitivity" if _sensitivity_applies(p, s) else "none"

    @property
    def taut_cables(self) -> bool:
        """Whether the taut-cable rows (every tension ≥ limits.tension_min) are on:
        limits.taut_cables, or when absent, on except under the relaxation."""
        taut = self.limits["taut_cables"]
        return not self.relaxed_cables if taut is None else taut

    def to_dict(self) -> dict:
        """Plain nested dict (copies); `from_dict(config.to_dict())` gives the same config."""
        return {s: copy.deepcopy(dict(getattr(self, s))) for s in SCHEMA}

    def replace(self, **sections) -> Config:
        """A new config with some sections' keys changed: replace(solver={"method": "joint"})
        (name, source and overlays kept)."""
        raw = self.to_dict()
        for sec, values in sections.items():
            raw[sec].update(values)
        return from_dict(raw, self.source, self.name, self.overlays)


def _one_line(text) -> str:
    return " ".join(str(text).split())


def _fail(source, where, reason):
    raise ConfigError(_one_line(f"{source}: {where}: {reason}"))


def _is_number(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _show(value, limit=60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _to_float(source, where, value) -> float:
    try:
        return float(value)
    except OverflowError:
        _fail(source, where, "must be a finite number, got an integer too large for a float")


def _num(v) -> str:
    return f"{v:g}" if isinstance(v, float) else _show(v)


def _check_bounds(source, where, value, f: Field):
    if isinstance(value, float) and not math.isfinite(value):
        _fail(source, where, f"must be a finite number, got {value}")
    if f.low is not None and (value <= f.low if f.strict else value < f.low):
        _fail(source, where, f"must be {'>' if f.strict else '>='} {f.low:g}, got {_num(value)}")
    if f.high is not None and value > f.high:
        _fail(source, where, f"must be <= {f.high:g}, got {_num(value)}")


def _coerce(source, where, value, f: Field):
    if f.kind == "bool":
        if not isinstance(value, bool):
            _fail(source, where, f"must be true or false, got {_show(value)}")
        return value
    if f.kind == "str":
        if not isinstance(value, str):
            _fail(source, where, f"must be a string, got {_show(value)}")
        if f.choices and value not in f.choices:
            _fail(source, where, f"must be one of {', '.join(f.choices)}; got {_show(value)}")
        return value
    if f.kind == "int":
        if not (isinstance(value, int) and not isinstance(value, bool)):
            _fail(source, where, f"must be an integer, got {_show(value)}")
        if f.choices and value not in f.choices:
            _fail(
                source,
                where,
                f"must be one of {', '.join(map(str, f.choices))}; got {_show(value)}",
            )
        _check_bounds(source, where, value, f)
        return value
    if f.kind == "float":
        if not _is_number(value):
            _fail(source, where, f"must be a number, got {_show(value)}")
        v = _to_float(source, where, value)
        _check_bounds(source, where, v, f)
        return v
    if f.kind == "rows":
        if not isinstance(value, list) or not all(
            isinstance(r, list) and len(r) == f.width and all(_is_number(v) for v in r)
            for r in value
        ):
            _fail(source, where, f"must be a list of [{f.width} numbers] rows, got {_show(value)}")
        out = [[_to_float(source, where, v) for v in r] for r in value]
        for r in out:
            for v in r:
                _check_bounds(source, where, v, f)
        return out
    # vector / weight: a list of numbers (weight: or a single number)
    if f.kind == "weight" and _is_number(value):
        v = _to_float(source, where, value)
        _check_bounds(source, where, v, f)
        return v
    if not isinstance(value, list) or not value or not all(_is_number(v) for v in value):
        what = "a number or a list of numbers" if f.kind == "weight" else "a list of numbers"
        _fail(source, where, f"must be {what}, got {_show(value)}")
    out = [_to_float(source, where, v) for v in value]
    for v in out:
        _check_bounds(source, where, v, f)
    return out


_BARE_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_\-]*")


def parse_override(text: str, source: str = "--set"):
    """'section.key=value' with value in TOML syntax (a bare word is a string).

    A malformed override raises ConfigError "SOURCE: --set TEXT: reason".
    """
    where = f"--set {text}"
    if not isinstance(text, str) or "=" not in text or "." not in text.split("=", 1)[0]:
        _fail(source, where, "expected section.key=value")
    lhs, rhs = text.split("=", 1)
    section, key = (part.strip() for part in lhs.split(".", 1))
    if not section or not key:
        _fail(source, where, "expected section.key=value")
    rhs = rhs.strip()
    if not rhs:
        _fail(source, where, "missing value after '='")
    try:
        value = tomllib.loads(f"v = {rhs}")["v"]
    except tomllib.TOMLDecodeError as e:
        if not _BARE_WORD.fullmatch(rhs):
            _fail(
                source,
                where,
                f"value is not valid TOML ({e}); quote strings, write lists as [1, 2, 3]",
            )
        value = rhs
    return section, key, value


def _check_sections(source, raw):
    """raw is a table of known sections, each a table of keys (a config or an overlay)."""
    if not isinstance(raw, dict):
        _fail(source, "<top level>", f"must be a table of sections, got {_show(raw)}")
    for section in raw:
        if section not in SCHEMA:
            _fail(source, f"[{section}]", f"unknown section (known: {', '.join(SCHEMA)})")
        if not isinstance(raw[section], dict):
            _fail(source, f"[{section}]", "must be a table of keys")


def _check_keys(source, section, given):
    fields = SCHEMA[section]
    for key in given:
        if key not in fields:
            _fail(source, f"{section}.{key}", f"unknown key (known: {', '.join(fields)})")


def from_dict(raw: dict, source: str = "<dict>", name: str = "config", overlays=()) -> Config:
    """Validate a nested dict (sections of keys) into a Config.

    Raises ConfigError (a ValueError) with one line "SOURCE: section.key: reason" for the first
    problem found. A key whose value is None counts as absent (for `Config.to_dict` round trips).
    overlays: recorded in `Config.overlays` (a re-validated config passes its own on).
    """
    _check_sections(source, raw)
    out = {}
    for section, fields in SCHEMA.items():
        given = {k: v for k, v in raw.get(section, {}).items() if v is not None}
        _check_keys(source, section, given)
        values = {}
        for key, f in fields.items():
            if key in given:
                values[key] = _coerce(source, f"{section}.{key}", given[key], f)
            elif f.required:
                _fail(source, f"{section}.{key}", "required field missing")
            else:
                values[key] = copy.deepcopy(f.default)
        out[section] = values
    _apply_preset(raw.get("formation", {}), out)
    _check_consistency(source, out)
    return Config(
        name=name,
        source=source,
        overlays=tuple(overlays),
        **{s: MappingProxyType(v) for s, v in out.items()},
    )


def body_models(problem) -> dict[str, Body]:
    """The body models of a problem section: {"load": PointMass, "agent": Quadrotor or
    PointMass} (jaxadmm.models), the source of every state and control width."""
    d, b, model = problem["dim"], problem["num_agents"], problem["cable_model"]
    if problem["agent"] == "quadrotor":
        agent = Quadrotor(cable_model=model)
    else:
        agent = double_integrator(d, model)
    return {"load": load_body(d, b, model), "agent": agent}


def body_sizes(problem) -> dict:
    """State and control widths of the load and the agents of a problem section:
    {"load": (nx, nu), "agent": (nx, nu)}; the cost weights' diagonals must match them."""
    return {name: (body.nx, body.nu) for name, body in body_models(problem).items()}


def _error_width(problem, body: Body) -> int:
    """Width of a body's state error, the diagonal of its Q and Qf (one less than nx with the
    quaternion attitude error of a quadrotor agent; a point mass has no attitude)."""
    qs = BodyProblem(body, problem["integrator"], problem["attitude_error"]).quaternion_start
    return error_dim(body.nx, qs)


def _formation_offsets(d, b, radius, height, azimuth_offset):
    """Agent positions relative to the load (as `team.formation_offsets`, without NumPy)."""
    out = []
    for i in range(b):
        az = 2 * math.pi * i / b + azimuth_offset
        if d == 3:
            out.append((radius * math.cos(az), radius * math.sin(az), height))
        else:
            out.append((radius * math.cos(az), height))
    return out


def preset_formation(preset: str, num_agents: int) -> dict:
    """The formation of a preset for b agents: radius, height, cable_length, azimuth_offset."""
    # RAL20: cables 50.73° from vertical; for L > 6 the larger geometry; L = 2 turned 90°
    radius, length = (1.2, 1.55) if num_agents <= 6 else (3.0, 3.875)
    return {
        "radius": radius,
        "cable_length": length,
        "height": math.sqrt(length**2 - radius**2),
        "azimuth_offset": math.pi / 2 if num_agents == 2 else 0.0,
    }


def _apply_preset(given: dict, c: dict):
    fm = c["formation"]
    if fm["preset"] is None:
        return
    for key, value in preset_formation(fm["preset"], c["problem"]["num_agents"]).items():
        if given.get(key) is None:
            fm[key] = value


def _sensitivity_applies(problem: dict, solver: dict) -> bool:
    """Whether the sensitivity coordination applies: the tension model without position
    copies (`jaxadmm/team/sensitivity.py`)."""
    return problem["cable_model"] == "tension" and not solver["position_copies"]


# the start that solver.presolve_agents "auto" resolves to, by cable model
AUTO_AGENT_START = {"force": "tracking", "tension": "rollout"}


def _check_retry(source, c):
    """solver.retry_start: an explicit start needs the presolve, quadrotor agents and a start
    other than the first solve's."""
    p, s = c["problem"], c["solver"]
    retry = s["retry_start"]
    if retry in ("auto", "none"):
        return
    if not s["presolve"] or p["agent"] != "quadrotor":
        _fail(
            source,
            "solver.retry_start",
            f"a second start needs solver.presolve and quadrotor agents; set 'none' or "
            f"'auto', got {retry!r}",
        )
    first = s["presolve_agents"]
    if first == "auto":
        first = AUTO_AGENT_START[p["cable_model"]]
    if retry == first:
        _fail(
            source,
            "solver.retry_start",
            f"would repeat the first solve's start (presolve_agents resolves to {first!r}); "
            f"set the other start, 'none' or 'auto', got {retry!r}",
        )


def _check_consistency(source, c):
    p, fm, ag, lo = c["problem"], c["formation"], c["agent"], c["load"]
    d, b = p["dim"], p["num_agents"]
    if p["agent"] == "quadrotor" and d != 3:
        _fail(source, "problem.dim", "quadrotors fly in 3-D; set dim = 3")
    if p["attitude_error"] and p["agent"] != "quadrotor":
        _fail(source, "problem.attitude_error", "only quadrotor states have an attitude")
    dt = p["horizon"] / (p["knots"] - 1)
    if not (math.isfinite(dt) and dt > 0.0):
        _fail(
            source,
            "problem.horizon",
            f"gives a time step horizon/(knots-1) = {dt:g} s; it must be a positive finite number",
        )
    for key in ("load_start", "load_goal"):
        v = fm[key]
        if v is not None and len(v) != d:
            _fail(source, f"formation.{key}", f"must have {d} entries (dim = {d}), got {len(v)}")
    if len(ag["inertia"]) != 3:
        _fail(source, "agent.inertia", f"must have 3 entries, got {len(ag['inertia'])}")
    v = fm["cable_length"]
    if isinstance(v, list) and len(v) != b:
        _fail(
            source,
            "formation.cable_length",
            f"must be one number or {b} (num_agents), got {len(v)}",
        )
    _check_retry(source, c)
    m, N = c["mpc"], c["problem"]["knots"]
    if m["min_horizon_knots"] > N:
        _fail(
            source,
            "mpc.min_horizon_knots",
            f"must be at most problem.knots = {N}, got {m['min_horizon_knots']}",
        )
    if m["horizon_knots"] is not None and m["horizon_knots"] > N:
        _fail(
            source,
            "mpc.horizon_knots",
            f"must be at most problem.knots = {N} (a plan cannot be longer than the problem), "
            f"got {m['horizon_knots']}",
        )
    if m["period"] is not None:
        dt = c["problem"]["horizon"] / (N - 1)
        knots = m["period"] / dt
        if abs(knots - round(knots)) > 1e-9 * max(1.0, knots) or round(knots) < 1:
            _fail(
                source,
                "mpc.period",
                f"must be a whole number of knot intervals of {dt:g} s, got {m['period']:g}",
            )
        if round(knots) > N - 1:
            _fail(source, "mpc.period", f"must be at most problem.horizon, got {m['period']:g}")
    if m["wind"] is not None and len(m["wind"]) != c["problem"]["dim"]:
        _fail(source, "mpc.wind", f"must have {c['problem']['dim']} entries, got {len(m['wind'])}")
    k = c["solver"]["agent_devices"]
    if b % k:
        _fail(
            source,
            "solver.agent_devices",
            f"must divide num_agents = {b} (each device solves num_agents/agent_devices "
            f"agents), got {k}",
        )
    if isinstance(ag["mass"], list) and len(ag["mass"]) != b:
        _fail(
            source, "agent.mass", f"must be one number or {b} (num_agents), got {len(ag['mass'])}"
        )

    # cost weights: a scalar, or a diagonal with one entry per state (error) / control
    models = body_models(p)
    for sec, weights in (("load", lo), ("agent", ag)):
        nx, nu = models[sec].nx, models[sec].nu
        ne = _error_width(p, models[sec])
        what = f"{p['agent']} agent" if sec == "agent" else "load"
        for key, n, unit in (("Q", ne, "state"), ("Qf", ne, "state"), ("R", nu, "control")):
            w = weights[key]
            if isinstance(w, list) and len(w) != n:
                width = (
                    "state-error width (attitude_error)"
                    if unit == "state" and ne != nx
                    else f"{unit} width"
                )
                _fail(
                    source,
                    f"{sec}.{key}",
                    f"must be one number or {n} entries (the {what}'s {width}), got {len(w)}",
                )

    # formation geometry: the cables must reach the agents' positions around the load
    offsets = _formation_offsets(d, b, fm["radius"], fm["height"], fm["azimuth_offset"])
    natural = [math.hypot(*o) for o in offsets]
    lengths = fm["cable_length"]
    if lengths is not None:
        per_agent = isinstance(lengths, list) and b > 1
        lengths = lengths if isinstance(lengths, list) else [lengths] * b
        for i, ell in enumerate(lengths):
            reach = math.hypot(*offsets[i][:-1])  # horizontal distance load -> agent i
            if ell <= reach:
                _fail(
                    source,
                    "formation.cable_length",
                    f"{ell:g} m must exceed the formation radius {fm['radius']:g} m"
                    + (f" (agent {i} is {reach:.6g} m away horizontally)" if d == 2 else ""),
                )
            expected = natural[i]
            if abs(ell - expected) > 1e-6 * max(1.0, expected):
                agent = f" (agent {i})" if per_agent else ""
                _fail(
                    source,
                    "formation.cable_length",
                    f"{ell:g} m{agent} disagrees with radius {fm['radius']:g} and height "
                    f"{fm['height']:g} (the formation puts the agent {expected:.6g} m from "
                    "the load)",
                )
    sep = fm["min_separation"]
    default_sep = sep is None
    if default_sep:
        sep = 2 * QUADROTOR_BODY_RADIUS if p["agent"] == "quadrotor" else 0.0
    for i in range(b):
        for j in range(i + 1, b):
            gap = math.dist(offsets[i], offsets[j])
            if gap < sep * (1 - 1e-9):
                why = (
                    f" (2 × quadrotor body radius {QUADROTOR_BODY_RADIUS:g} m)"
                    if default_sep
                    else ""
                )
                _fail(
                    source,
                    "formation.radius",
                    f"{fm['radius']:g} m puts agents {i} and {j} {gap:.3g} m apart, closer "
                    f"than the minimum separation {sep:g} m{why}",
                )
    s = c["solver"]
    if s["coordination"] == "sensitivity" and not _sensitivity_applies(c["problem"], s):
        _fail(
            source,
            "solver.coordination",
            "'sensitivity' needs problem.cable_model = \"tension\" without solver.position_copies",
        )
    _check_constraints(source, c)
    _check_batch(source, c)


def _check_constraints(source, c):
    """[limits], [obstacles], [waypoint] against the problem."""
    p, lim, ob, wp = c["problem"], c["limits"], c["obstacles"], c["waypoint"]
    d, b = p["dim"], p["num_agents"]
    lo, hi = lim["thrust_min"], lim["thrust_max"]
    if lo is not None and hi is not None and lo >= hi:
        _fail(source, "limits.thrust_max", f"{hi:g} must exceed limits.thrust_min {lo:g}")
    lo, hi = lim["floor"], lim["ceiling"]
    if lo is not None and hi is not None and lo >= hi:
        _fail(source, "limits.ceiling", f"{hi:g} must be above limits.floor {lo:g}")
    if lim["taut_cables"] and p["cable_model"] == "force" and p["cable_direction"] == "free":
        _fail(
            source,
            "limits.taut_cables",
            'the relaxation problem.cable_direction = "free" has no tensions; use "along" '
            "for taut cables",
        )
    for key in ("vertical", "horizontal"):
        rows = ob[key]
        if rows is None:
            continue
        if d != 3:
            _fail(source, f"obstacles.{key}", "cylinder obstacles need dim = 3")
        for i, r in enumerate(rows):
            if r[2] <= 0.0:
                _fail(source, f"obstacles.{key}", f"row {i}: radius must be > 0, got {r[2]:g}")
    if wp["knot"] is None:
        if wp["load"] is not None or wp["agents"] is not None:
            _fail(source, "waypoint.knot", "required field missing (waypoint positions given)")
        return
    if wp["knot"] > p["knots"]:
        _fail(source, "waypoint.knot", f"{wp['knot']} exceeds problem.knots = {p['knots']}")
    if wp["load"] is None or wp["agents"] is None:
        _fail(
            source,
            "waypoint.load" if wp["load"] is None else "waypoint.agents",
            "required field missing (a waypoint needs the load and every agent)",
        )
    if len(wp["load"]) != d:
        _fail(source, "waypoint.load", f"must have {d} entries (dim = {d}), got {len(wp['load'])}")
    if len(wp["agents"]) != b or d != 3:
        _fail(
            source,
            "waypoint.agents",
            f"must have {b} rows of 3 numbers (num_agents = {b}, dim = 3), got {len(wp['agents'])}",
        )


def _check_batch(source, c):
    """[batch]: every range a [low, high] pair; every sampled formation valid (the extreme
    radius keeps the agents apart, cables longer than the largest radius)."""
    p, fm, bt = c["problem"], c["formation"], c["batch"]
    d, b = p["dim"], p["num_agents"]
    for key in BATCH_RANGES:
        r = bt[key]
        if r is None:
            continue
        if len(r) != 2:
            _fail(source, f"batch.{key}", f"must be a range [low, high], got {len(r)} entries")
        if r[0] > r[1]:
            _fail(source, f"batch.{key}", f"low {r[0]:g} exceeds high {r[1]:g}")
    if bt["height"] is not None and bt["cable_length"] is not None:
        _fail(
            source,
            "batch.cable_length",
            "give a range of height or of cable_length, not "
            "both (the height follows from length and radius)",
        )
    if bt["goal_heading"] is not None and d != 3:
        _fail(source, "batch.goal_heading", "needs dim = 3 (2-D loads move along x only)")
    r_low, r_high = bt["radius"] if bt["radius"] is not None else (fm["radius"], fm["radius"])
    if bt["cable_length"] is not None:
        if bt["cable_length"][0] <= r_high:  # the horizontal reach is at most the radius
            _fail(
                source,
                "batch.cable_length",
                f"low {bt['cable_length'][0]:g} m must exceed the largest radius {r_high:g} m",
            )
    if bt["radius"] is not None and b > 1:
        sep = fm["min_separation"]
        default_sep = sep is None
        if default_sep:
            sep = 2 * QUADROTOR_BODY_RADIUS if p["agent"] == "quadrotor" else 0.0
        # every pair's distance grows with the radius: the smallest radius decides
        offsets = _formation_offsets(d, b, r_low, 1.0, 0.0)
        gap = min(math.dist(offsets[i], offsets[j]) for i in range(b) for j in range(i + 1, b))
        if gap < sep * (1 - 1e-9):
            _fail(
                source,
                "batch.radius",
                f"low {r_low:g} m puts agents {gap:.3g} m apart, closer than the minimum "
                f"separation {sep:g} m",
            )


def _read_toml(path: pathlib.Path, source: str) -> dict:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(_one_line(f"{source}: file not found")) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(_one_line(f"{source}: cannot read: {e}")) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(_one_line(f"{source}: TOML syntax error: {e}")) from None


def builtin_path(name: str = DEFAULT_CONFIG):
    """Path of a config shipped inside the package (jaxadmm/app/data/NAME.toml)."""
    return resources.files("jaxadmm.app") / "data" / f"{name}.toml"


def read_overlay(overlay, index: int = 1) -> tuple[dict, str]:
    """Read and check an overlay: a partial config, as a TOML file path or a dict of sections.

    -> (raw sections, source). Every section and key must be in `SCHEMA` and every value
    valid for its field on its own (the checks between fields run on the layered config);
    a problem raises ConfigError "OVERLAY: section.key: reason", OVERLAY the file (or
    "<overlay INDEX>" for a dict). A None value in a dict resets the key to its default.
    """
    if isinstance(overlay, Mapping):
        source, raw = f"<overlay {index}>", copy.deepcopy(dict(overlay))
        raw = {k: dict(v) if isinstance(v, Mapping) else v for k, v in raw.items()}
    elif isinstance(overlay, (str, os.PathLike)):
        source = str(overlay)
        raw = _read_toml(pathlib.Path(overlay), source)
    else:
        raise ConfigError(
            _one_line(f"overlay {_show(overlay)}: expected a TOML file path or a dict of sections")
        )
    _check_sections(source, raw)
    for section, given in raw.items():
        _check_keys(source, section, given)
        for key, value in given.items():
            if value is not None:
                _coerce(source, f"{section}.{key}", value, SCHEMA[section][key])
    return raw, source


def _set(raw: dict, source: str, section: str, key: str, value):
    if not isinstance(raw.setdefault(section, {}), dict):
        _fail(source, f"[{section}]", "must be a table of keys")
    raw[section][key] = value


def load_config(path=None, overrides=None, overlays=()) -> Config:
    """Read and validate a config. path None: the built-in default (3 quadrotors, R19 C).

    overlays: partial configs applied in order after the config file (a later one wins): TOML
    file paths (configs/overlays/*.toml) or dicts of sections, each checked as `read_overlay`
    says; recorded in `Config.overlays`. overrides, applied last: iterable of
    'section.key=value' strings (the CLI's --set), or a dict {(section, key): value}.
    Raises ConfigError (a ValueError) with one line "FILE: section.key: reason"; nothing is
    compiled or written before the whole config is valid.
    """
    if path is None:
        p = pathlib.Path(str(builtin_path()))
        source, name = f"<built-in {DEFAULT_CONFIG}>", DEFAULT_CONFIG
    else:
        p = pathlib.Path(path)
        source, name = str(path), p.stem
    raw = _read_toml(p, source)
    if isinstance(overlays, (str, os.PathLike, Mapping)):
        overlays = [overlays]
    applied = []
    for i, overlay in enumerate(overlays or (), start=1):
        layer, layer_source = read_overlay(overlay, i)
        for section, given in layer.items():
            for key, value in given.items():
                _set(raw, source, section, key, value)
        applied.append(layer_source)
    if isinstance(overrides, str):
        overrides = [overrides]
    if isinstance(overrides, dict):
        items = []
        for k, value in overrides.items():
            if not (isinstance(k, tuple) and len(k) == 2):
                _fail(source, f"override {_show(k)}", "expected a (section, key) pair")
            items.append((k, value))
    else:
        items = [
            ((sec, key), v)
            for sec, key, v in (parse_override(t, source) for t in (overrides or []))
        ]
    for (section, key), value in items:
        _set(raw, source, section, key, value)
    return from_dict(raw, source, name, applied)
