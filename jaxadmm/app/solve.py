"""The user-facing solve: config -> team problem -> ADMM or joint solve -> `Solution`.

`solve(config, method)` builds the team, compiles the solver ahead of time (timed apart from
the solve; JAX's persistent compilation cache makes a repeat of the same shapes skip it), runs
it once and returns NumPy arrays, histories, the status and the timings.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import numpy as np

from jaxadmm.app import build
from jaxadmm.app.config import METHODS, Config, ConfigError, from_dict
from jaxadmm.core import auglag, ilqr
from jaxadmm.core.status import Status
from jaxadmm.team import admm, joint, rounds
from jaxadmm.team import model as tm


@dataclasses.dataclass
class Solution:
    """The outcome of one solve (NumPy arrays; shapes as in the result-file format).

    t: (N,), load_states: (N, 2d), load_controls: (N-1, nuL), agent_states: (b, N, nx),
    agent_controls: (b, N-1, nu); histories: dict of (K,) arrays per outer iteration
    (max_violation, cost, penalty, primal_residual, dual_residual, cable_length_error);
    iterates: optional (iterate_load_states (K, N, 2d), iterate_agent_states (K, b, N, nx)).
    """

    method: str
    status: str
    status_code: int
    converged: bool
    outer_iterations: int
    cost: float
    max_violation: float
    max_cable_length_error_m: float
    solve_time_s: float
    compile_time_s: float
    t: np.ndarray
    load_states: np.ndarray
    load_controls: np.ndarray
    agent_states: np.ndarray
    agent_controls: np.ndarray
    history: dict
    config: Config
    iterates: Any = None

    def summary(self) -> dict:
        """The summary.json fields."""
        return {
            "status": self.status,
            "converged": self.converged,
            "method": self.method,
            "outer_iterations": self.outer_iterations,
            "solve_time_s": self.solve_time_s,
            "compile_time_s": self.compile_time_s,
            "cost": self.cost,
            "max_violation": self.max_violation,
            "max_cable_length_error_m": self.max_cable_length_error_m,
            "load_start": self.load_states[0, : self.load_states.shape[1] // 2].tolist(),
            "load_goal": self.config_goal(),
            "model": model_summary(self.config),
            "config": self.config.name,
            "obstacles": obstacle_summary(self.config),
            "limits": {
                k: v for k, v in self.config.limits.items() if v is not None and v is not False
            },
        }

    def config_goal(self):
        team_goal = self.config.formation["load_goal"]
        if team_goal is None:
            d = self.load_states.shape[1] // 2
            return (self.load_states[0, :d] + np.eye(d)[0] * 10.0).tolist()
        return list(team_goal)


def model_summary(config: Config) -> dict:
    """The `model` block of summary.json."""
    p, fm, ag = config.problem, config.formation, config.agent
    b = p["num_agents"]
    if fm["cable_length"] is None:
        offsets = tm.formation_offsets(
            p["dim"], b, fm["radius"], fm["height"], fm["azimuth_offset"]
        )
        lengths = np.linalg.norm(offsets, axis=1).tolist()
    else:
        lengths = np.broadcast_to(np.array(fm["cable_length"], float), (b,)).tolist()
    compat = p["report_compat"]
    mask = [1.0] * b
    if compat and p["agent"] == "double_integrator" and p["dim"] == 3 and b >= 3:
        mask[2] = 0.0
    return {
        "dim": p["dim"],
        "agent": p["agent"],
        "num_agents": b,
        "cable_model": p["cable_model"],
        "integrator": p["integrator"],
        "dt": config.dt,
        "N": p["knots"],
        "agent_mass": ag["mass"],
        "load_mass": config.load["mass"],
        "cable_length": lengths,
        "inertia": list(ag["inertia"]),
        "arm_length": ag["arm_length"],
        "km": ag["km"],
        "report_compat": compat,
        "load_gravity": not (compat and p["agent"] == "quadrotor"),
        "load_cable_mask": mask,
        "quat_mode": "rotation",
    }


def obstacle_summary(config: Config) -> list:
    """The `obstacles` list of summary.json (the viewer draws them): cylinders with their own
    radius and the clearance each kind of body keeps."""
    ob = config.obstacles
    extra = {
        "agent_clearance": config.clearance("agent"),
        "load_clearance": config.clearance("load"),
    }
    out = [
        dict(kind="vertical_cylinder", x=x, y=y, radius=r, **extra)
        for x, y, r in ob["vertical"] or []
    ]
    out += [
        dict(kind="horizontal_cylinder", x=x, z=z, radius=r, **extra)
        for x, z, r in ob["horizontal"] or []
    ]
    return out


def admm_settings(config: Config) -> admm.Settings:
    s = config.solver
    return admm.Settings(
        constraint_tolerance=s["constraint_tolerance"],
        dual_tolerance=s["dual_tolerance"],
        penalty_initial=s["penalty_initial"],
        penalty_scaling=s["penalty_scaling"],
        penalty_max=s["penalty_max"],
        newton_penalty_ratio=s["newton_penalty_ratio"],
        penalty_hold=s["penalty_hold_iterations"],
        inner=ilqr.Settings(cost_tolerance=s["inner_cost_tolerance"]),
        inner_iterations=s["inner_max_iterations"],
        inner_first_iterations=s["inner_first_max_iterations"] or s["inner_max_iterations"],
    )


def joint_settings(config: Config) -> auglag.Settings:
    s = config.solver
    return auglag.Settings(
        constraint_tolerance=s["joint_constraint_tolerance"],
        penalty_initial=s["joint_penalty_initial"],
        penalty_scaling=s["joint_penalty_scaling"],
        penalty_max=s["penalty_max"],
        inner=ilqr.Settings(cost_tolerance=s["joint_inner_cost_tolerance"]),
    )


def presolve_mode(config: Config) -> str:
    """admm.init's presolve: "none", or solver.presolve_cost when solver.presolve is on."""
    s = config.solver
    return s["presolve_cost"] if s["presolve"] else "none"


def admm_static(config: Config, method: str, progress: bool = False) -> dict:
    s = config.solver
    return dict(
        order="load_first" if method == "admm" else "agents_first",
        schedule=s["penalty_schedule"],
        max_outer_iterations=s["max_outer_iterations"],
        inner_max_iterations=max(s["inner_max_iterations"], s["inner_first_max_iterations"]),
        store_iterates=s["store_iterates"],
        progress=progress,
        presolve=presolve_mode(config),
    )


def _timed_compile(fn, *args, **static):
    t0 = time.perf_counter()
    compiled = fn.lower(*args, **static).compile()
    return compiled, time.perf_counter() - t0


def _timed_run(compiled, *args):
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, time.perf_counter() - t0


def solve(config: Config, method: str | None = None, progress: bool = False) -> Solution:
    """Solve the team problem of `config` with `method` (default config.solver.method), in
    the precision of problem.dtype (`build.precision`).

    progress: call the hook registered with `admm.set_progress_hook` after every ADMM outer
    iteration (compiled in only when asked, so a plain solve is not slowed).
    """
    config = from_dict(config.to_dict(), config.source, config.name)  # re-check: ConfigError
    method = method or config.solver["method"]
    if method not in METHODS:
        raise ConfigError(
            f"{config.source}: solver.method: must be one of {', '.join(METHODS)}; got {method!r}"
        )
    with build.precision(config):
        return _solve(config, method, progress)


def _solve(config: Config, method: str, progress: bool) -> Solution:
    team, data, guess = build.from_config(config)
    if method == "rounds":
        s = config.solver
        settings = joint_settings(config)
        static = dict(
            max_rounds=s["max_rounds"],
            al_iterations=s["max_outer_iterations"],
            inner_max_iterations=s["joint_inner_max_iterations"],
        )
        tol = np.asarray(s["constraint_tolerance"], data.x0_load.dtype)
        compiled, t_compile = _timed_compile(
            rounds.solve, team, data, guess.UL, guess.UA, settings, tol, **static
        )
        sol, t_solve = _timed_run(compiled, data, guess.UL, guess.UA, settings, tol)
        return admm_solution(config, method, jax.tree.map(np.asarray, sol), t_solve, t_compile)
    if method != "joint":
        settings = admm_settings(config)
        static = admm_static(config, method, progress)
        compiled, t_compile = _timed_compile(
            admm.solve, team, data, guess.UL, guess.UA, settings, **static
        )
        sol, t_solve = _timed_run(compiled, data, guess.UL, guess.UA, settings)
        return admm_solution(config, method, jax.tree.map(np.asarray, sol), t_solve, t_compile)
    s = config.solver
    static = dict(
        max_outer_iterations=s["max_outer_iterations"],
        inner_max_iterations=s["joint_inner_max_iterations"],
    )
    settings = joint_settings(config)
    compiled, t_compile = _timed_compile(
        joint.solve, team, data, guess.UL, guess.UA, settings, **static
    )
    (sol, XL, UL, XA, UA), t_solve = _timed_run(compiled, data, guess.UL, guess.UA, settings)
    outer = int(sol.outer_iterations)
    return _solution(
        config,
        method,
        int(sol.status),
        outer,
        float(tm.team_cost(team, data, XL, UL, XA, UA)),
        float(sol.max_violation),
        float(np.max(tm.cable_length_error(team, data, XL, XA))),
        t_solve,
        t_compile,
        XL,
        UL,
        XA,
        UA,
        {"max_violation": sol.violation_history[:outer], "cost": sol.cost_history[:outer]},
    )


def admm_solution(
    config: Config, method: str, sol: admm.Solution, t_solve: float, t_compile: float
) -> Solution:
    """A `Solution` from one (unbatched) `admm.Solution` (also a lane of a batched one)."""
    K = int(sol.outer_iterations)
    iterates = None
    if sol.iterates is not None:
        iterates = (np.asarray(sol.iterates[0][:K]), np.asarray(sol.iterates[1][:K]))
    history = {k: np.asarray(v)[:K] for k, v in sol.history._asdict().items()}
    return _solution(
        config,
        method,
        int(sol.status),
        K,
        float(sol.cost),
        float(sol.max_violation),
        float(sol.cable_length_error),
        t_solve,
        t_compile,
        sol.XL,
        sol.UL,
        sol.XA,
        sol.UA,
        history,
        iterates,
    )


def _solution(
    config,
    method,
    status,
    outer,
    cost,
    violation,
    length_error,
    t_solve,
    t_compile,
    XL,
    UL,
    XA,
    UA,
    history,
    iterates=None,
) -> Solution:
    # the exported arrays: the load's controls are the forces ON the load, the agents' cable
    # inputs the forces ON the agents (or tensions); nothing is post-processed
    return Solution(
        method=method,
        status=Status(status).label,
        status_code=status,
        converged=status == Status.CONVERGED and bool(np.isfinite(violation)),
        outer_iterations=outer,
        cost=cost,
        max_violation=violation,
        max_cable_length_error_m=length_error,
        solve_time_s=t_solve,
        compile_time_s=t_compile,
        t=np.arange(config.problem["knots"]) * config.dt,
        load_states=np.asarray(XL),
        load_controls=np.asarray(UL),
        agent_states=np.asarray(XA),
        agent_controls=np.asarray(UA),
        history={k: np.asarray(v) for k, v in history.items()},
        config=config,
        iterates=iterates,
    )
