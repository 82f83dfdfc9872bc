"""The user-facing solve: config -> team problem -> ADMM or joint solve -> `Solution`.

`solve(config, method)` builds the team, compiles the solver ahead of time (timed apart from
the solve; with the CLI's caches on, `cache.compiled` takes the traced program of a shape seen
before from disk and XLA's persistent cache its executable), runs it once and returns NumPy
arrays, histories, the status and the timings.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from jaxadmm.app import build, cache
from jaxadmm.app.config import METHODS, Config, ConfigError, from_dict
from jaxadmm.core import auglag, ilqr
from jaxadmm.core.status import Status, tally
from jaxadmm.team import admm, joint, optimality, rounds
from jaxadmm.team import model as tm
from jaxadmm.team.subproblems import AGENT_AXIS


@dataclasses.dataclass
class Solution:
    """The outcome of one solve (NumPy arrays; shapes as in the result-file format).

    t: (N,), load_states: (N, 2d), load_controls: (N-1, nuL), agent_states: (b, N, nx),
    agent_controls: (b, N-1, nu); history: dict of (K,) arrays per outer iteration (round)
    with max_violation and cost always; ADMM adds penalty, primal_residual, dual_residual,
    cable_length_error, inner_iterations (`admm.History`), the rounds primal_residual,
    agent_motion, cable_length_error, inner_iterations (`rounds.History`);
    iterates: optional (iterate_load_states (K, N, 2d), iterate_agent_states (K, b, N, nx));
    stop_tests: the tests that define "converged" for the method, each {"value",
    "tolerance", "passed"} at the returned iterate (`stop_tests`); presolve: the status label
    of the presolve ADMM or the rounds started from (None without one); optimality: the
    first-order certificate of the returned plan (`certificate`; not a stop test), None until
    `solve` or a batch computes it; inner_stops: {status label: count} over every inner solve
    (ADMM's subproblem iLQR solves, the joint solve's iLQR solves, the rounds' AL-iLQR
    solves): "stalled" ones stopped because their cost stopped changing, not on a
    stationarity test; coordination_fallback: the outer iteration at which ADMM's sensitivity
    coordination fell back to plain ADMM (`admm.Guard`), None if it did not or had none;
    retry: ADMM's second solve from the other quadrotor start after one that did not
    converge (`with_retry`), None where there was none.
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
    stop_tests: dict = dataclasses.field(default_factory=dict)
    presolve: str | None = None
    optimality: dict | None = None
    inner_stops: dict = dataclasses.field(default_factory=dict)
    coordination_fallback: int | None = None
    retry: dict | None = None

    def summary(self) -> dict:
        """The summary.json fields (`results.summary`)."""
        from jaxadmm.app import results

        return results.summary(self)

    def config_goal(self) -> list:
        """The load's goal position: `Config.load_goal` from the load's initial position."""
        d = self.load_states.shape[1] // 2
        return self.config.load_goal(start=self.load_states[0, :d]).tolist()


def admm_settings(config: Config, method: str | None = None) -> admm.Settings:
    """ADMM's numeric settings for `method` (default `Config.admm_method`), the inner caps
    resolved for its coordination (`Config.inner_caps`)."""
    s = config.solver
    cap, first = config.inner_caps(method or config.admm_method)
    return admm.Settings(
        constraint_tolerance=s["constraint_tolerance"],
        dual_tolerance=s["dual_tolerance"],
        penalty_initial=s["penalty_initial"],
        penalty_scaling=s["penalty_scaling"],
        penalty_max=s["penalty_max"],
        newton_penalty_ratio=config.newton_ratio(),
        distance_penalty_ratio=config.distance_ratio(),
        goal_penalty_ratio=config.goal_ratio(),
        first_knot_penalty_ratio=config.first_knot_ratio(),
        penalty_hold=s["penalty_hold_iterations"],
        inner=ilqr.Settings(cost_tolerance=s["inner_cost_tolerance"]),
        inner_iterations=cap,
        inner_first_iterations=first,
        sensitivity_penalty_initial=s["sensitivity_penalty_initial"],
        sensitivity_weight=s["sensitivity_weight"],
        sensitivity_start=s["sensitivity_start"],
        sensitivity_penalty_scaling=s["sensitivity_penalty_scaling"],
        sensitivity_fallback=s["sensitivity_fallback"],
        anderson_start=s["anderson_start"],
        anderson_guard=s["anderson_guard"],
    )


def joint_settings(config: Config) -> auglag.Settings:
    s = config.solver
    return auglag.Settings(
        constraint_tolerance=s["joint_constraint_tolerance"],
        penalty_initial=s["joint_penalty_initial"],
        penalty_scaling=s["joint_penalty_scaling"],
        penalty_max=s["joint_penalty_max"],
        inner=ilqr.Settings(cost_tolerance=s["joint_inner_cost_tolerance"]),
    )


def presolve_mode(config: Config) -> str:
    """admm.init's presolve: "none", or solver.presolve_cost when solver.presolve is on."""
    s = config.solver
    return s["presolve_cost"] if s["presolve"] else "none"


def agent_mesh(config: Config):
    """The 1-D mesh ("agents",) of the first solver.agent_devices devices, or None for one.
    ConfigError when JAX sees fewer devices."""
    k = config.solver["agent_devices"]
    if k == 1:
        return None
    devices = jax.devices()
    if k > len(devices):
        raise ConfigError(
            f"{config.source}: solver.agent_devices: JAX sees {len(devices)} device(s) "
            f"({devices[0].platform}; on CPU, XLA_FLAGS=--xla_force_host_platform_device_count"
            f"=K gives K), got {k}"
        )
    return jax.sharding.Mesh(np.array(devices[:k]), (AGENT_AXIS,))


def admm_static(config: Config, method: str, progress: Callable | None = None) -> dict:
    """The static (compile-time) arguments of `admm.solve` for `config` and `method`, but the
    agents' mesh (`agent_mesh`); progress: None or the host callback of `admm.step`. The
    Anderson memory is solver.anderson_memory where the coordination is "none", else 0."""
    s = config.solver
    coordination = config.coordination(method)
    return dict(
        order="load_first" if method == "admm" else "agents_first",
        schedule=s["penalty_schedule"],
        max_outer_iterations=s["max_outer_iterations"],
        inner_max_iterations=max(config.inner_caps(method)),
        store_iterates=s["store_iterates"],
        progress=progress,
        presolve=presolve_mode(config),
        agent_start=config.agent_start(),
        coordination=coordination,
        anderson_memory=s["anderson_memory"] if coordination == "none" else 0,
    )


def _timed_compile(name, fn, static_positional, args, static, serializable=True):
    """Compile fn(*static_positional, *args, **static) through `cache.compiled` (the traced
    program comes from the exported cache when the CLI's caches are on). -> (compiled, seconds
    of tracing, lowering and compiling)."""
    bound = functools.partial(fn, *static_positional)
    key = f"{name}|{static_positional!r}"
    c = cache.compiled(key, bound, args, static, serializable=serializable)
    return c, c.trace_s + c.compile_s


def _timed_run(compiled, *args):
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    return out, time.perf_counter() - t0


def solve(config: Config, method: str | None = None, progress: Callable | None = None) -> Solution:
    """Solve the team problem of `config` with `method` (default config.solver.method), in
    the precision of problem.dtype (`build.precision`).

    progress: None, or fn(iteration, max_violation, dual_residual, cost, penalty, XL, XA)
    called on the host after every ADMM outer iteration (methods admm and admm-parallel; a
    host callback compiled in only when given, so a plain solve is not slowed; the solver is
    compiled for that function).
    """
    # re-check: ConfigError
    config = from_dict(config.to_dict(), config.source, config.name, config.overlays)
    method = method or config.solver["method"]
    if method not in METHODS:
        raise ConfigError(
            f"{config.source}: solver.method: must be one of {', '.join(METHODS)}; got {method!r}"
        )
    mesh = agent_mesh(config) if method in ("admm", "admm-parallel") else None
    with build.precision(config):
        team, data, guess = build.from_config(config)
        out = _solve(config, method, progress, team, data, guess, mesh)
        out.optimality = certificate(config, team, data, out.load_controls, out.agent_controls)
        return out


def certificate(config: Config, team: tm.Team, data: tm.TeamData, UL, UA) -> dict:
    """The first-order certificate of a plan (`optimality.certify`; rows active within
    solver.constraint_tolerance) against solver.optimality_tolerance, with its compile time.
    Not a stop test: it reports whether the plan returned is stationary, whatever stopped the
    solver."""
    s = config.solver
    dtype = data.x0_load.dtype
    args = (
        data,
        np.asarray(UL, dtype),
        np.asarray(UA, dtype),
        np.asarray(s["constraint_tolerance"], dtype),
    )
    compiled, t_compile = _timed_compile(
        "optimality.certify", optimality.certify, (team,), args, {}
    )
    c = finite_certificate(compiled(*args), team, *args)
    return {**optimality_test(c, s["optimality_tolerance"]), "compile_s": t_compile}


def finite_certificate(c, team: tm.Team, data, UL, UA, active_tolerance):
    """The compiled certificate c of the plan (UL, UA) as NumPy, or `host_certificate` where
    its least squares failed (NaN). -> `optimality.Certificate`."""
    c = jax.tree.map(np.asarray, c)
    return c if np.isfinite(c.relative) else host_certificate(team, data, UL, UA, active_tolerance)


_stationarity_rows = jax.jit(optimality.stationarity_rows, static_argnums=0)


def host_certificate(team: tm.Team, data, UL, UA, active_tolerance) -> optimality.Certificate:
    """`optimality.certify` with the least squares on the host (NumPy's lstsq): the fallback
    where LAPACK's SVD inside the compiled certificate failed (NaN)."""
    g, G, rows = jax.tree.map(np.asarray, _stationarity_rows(team, data, UL, UA, active_tolerance))
    if not (np.all(np.isfinite(g)) and np.all(np.isfinite(G))):  # a non-finite plan
        return jax.tree.map(np.asarray, optimality.from_residual(g, np.full_like(g, np.nan), rows))
    y = np.linalg.lstsq(G.T, -g, rcond=optimality.RCOND)[0]
    return jax.tree.map(np.asarray, optimality.from_residual(g, g + G.T @ y, rows))


def optimality_test(c: optimality.Certificate, tolerance) -> dict:
    """summary.json's "optimality" from one `Certificate` (NumPy scalars): the relative
    stationarity against tolerance, with its parts."""
    test = _test(c.relative, tolerance)
    test.update(
        stationarity=float(c.stationarity),
        gradient=float(c.gradient),
        active_rows=int(c.rows),
        variables=int(c.variables),
    )
    return test


def _solve(
    config: Config, method: str, progress: Callable | None, team, data, guess, mesh=None
) -> Solution:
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
            "rounds.solve", rounds.solve, (team,), (data, guess.UL, guess.UA, settings, tol), static
        )
        sol, t_solve = _timed_run(compiled, data, guess.UL, guess.UA, settings, tol)
        return rounds_solution(config, jax.tree.map(np.asarray, sol), t_solve, t_compile)
    if method != "joint":
        first = _admm(config, method, progress, team, data, guess, mesh)
        start = config.retry_start()
        if first.converged or start is None:
            return first
        again = _admm(retry_config(config), method, progress, team, data, guess, mesh)
        return with_retry(first, again, start)
    s = config.solver
    static = dict(
        max_outer_iterations=s["max_outer_iterations"],
        inner_max_iterations=s["joint_inner_max_iterations"],
    )
    settings = joint_settings(config)
    compiled, t_compile = _timed_compile(
        "joint.solve", joint.solve, (team,), (data, guess.UL, guess.UA, settings), static
    )
    (sol, XL, UL, XA, UA), t_solve = _timed_run(compiled, data, guess.UL, guess.UA, settings)
    outer = int(sol.outer_iterations)
    out = _solution(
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
    out.stop_tests = stop_tests(config, method, sol)
    out.inner_stops = tally(sol.inner_statuses)
    return out


def _admm(config, method, progress, team, data, guess, mesh) -> Solution:
    """One ADMM solve (methods admm and admm-parallel) -> `Solution`."""
    settings = admm_settings(config, method)
    static = dict(admm_static(config, method, progress), agent_mesh=mesh)
    compiled, t_compile = _timed_compile(
        "admm.solve",
        admm.solve,
        (team,),
        (data, guess.UL, guess.UA, settings),
        static,
        # programs over a device mesh are compiled for those devices: not exported
        serializable=progress is None and mesh is None,
    )
    sol, t_solve = _timed_run(compiled, data, guess.UL, guess.UA, settings)
    return admm_solution(config, method, jax.tree.map(np.asarray, sol), t_solve, t_compile)


def retry_config(config: Config) -> Config:
    """The config of ADMM's second solve (`Config.retry_start`): the quadrotors start from
    the retry start, and no third solve."""
    start = config.retry_start()
    return config.replace(solver={"presolve_agents": start, "retry_start": "none"})


def with_retry(first: Solution, again: Solution, start: str) -> Solution:
    """The plan kept after a second solve from the quadrotor start `start` (the first did not
    converge), by `_rank`: a converged plan first, then one that passes the primal test (the
    lower cost of two such), then the lower max |c| (NaN counts as worse); a tie keeps the
    first. The kept plan with the first's config (its summary reads as the solve the user
    asked for), times summed over both solves, and `retry`: {"agent_start", "kept" ("first"
    or "retry"), "first" and "retry": each one's status, converged, outer_iterations, cost,
    max_violation}."""

    def brief(x: Solution) -> dict:
        return {
            "status": x.status,
            "converged": x.converged,
            "outer_iterations": x.outer_iterations,
            "cost": x.cost,
            "max_violation": x.max_violation,
        }

    better = _rank(again) < _rank(first)
    kept = again if better else first
    out = dataclasses.replace(
        kept,
        config=first.config,
        solve_time_s=first.solve_time_s + again.solve_time_s,
        compile_time_s=first.compile_time_s + again.compile_time_s,
    )
    out.retry = {
        "agent_start": start,
        "kept": "retry" if better else "first",
        "first": brief(first),
        "retry": brief(again),
    }
    return out


def _rank(x: Solution) -> tuple:
    """The order of `with_retry`'s plans (lower is better): (not converged, not feasible by
    the primal test, cost where feasible else max |c|), NaN as +inf."""
    feasible = bool(x.stop_tests.get("primal", {}).get("passed", False))
    value = x.cost if feasible else x.max_violation
    value = float(value) if np.isfinite(value) else math.inf
    return (not x.converged, not feasible, value)


def _test(value, tolerance) -> dict:
    value, tolerance = float(value), float(tolerance)
    return {"value": value, "tolerance": tolerance, "passed": bool(value <= tolerance)}


def stop_tests(config: Config, method: str, sol) -> dict:
    """The stop tests that define "converged" for `method`, at the returned iterate of `sol`
    (NumPy leaves): ADMM's primal test max|c| ≤ constraint_tolerance and dual test
    dual ≤ dual_tolerance·max(1, max|λ|) over the coupling rows (`duals.dual_scale`; the
    ADMM stop also needs no inner line-search failure); the joint solve's max|c| ≤
    joint_constraint_tolerance (after an inner solve that converged or stalled); the rounds' max|c| ≤
    constraint_tolerance."""
    s = config.solver
    if method == "joint":
        return {"primal": _test(sol.max_violation, s["joint_constraint_tolerance"])}
    if method == "rounds":
        return {"primal": _test(sol.max_violation, s["constraint_tolerance"])}
    scale = float(sol.dual_scale)
    dual = _test(sol.dual_residual, s["dual_tolerance"] * scale)
    dual.update(relative_tolerance=s["dual_tolerance"], scale=scale)
    return {"primal": _test(sol.primal_residual, s["constraint_tolerance"]), "dual": dual}


def admm_solution(
    config: Config, method: str, sol: admm.Solution, t_solve: float, t_compile: float
) -> Solution:
    """A `Solution` from one (unbatched) `admm.Solution` (also a lane of a batched one)."""
    K = int(sol.outer_iterations)
    iterates = None
    if sol.iterates is not None:
        iterates = (np.asarray(sol.iterates[0][:K]), np.asarray(sol.iterates[1][:K]))
    out = _team_solution(config, method, sol, K, t_solve, t_compile, iterates)
    out.stop_tests = stop_tests(config, method, sol)
    if presolve_mode(config) != "none":
        out.presolve = Status(int(sol.presolve_status)).label
    if int(sol.fallback) >= 0:
        out.coordination_fallback = int(sol.fallback)
    return out


def rounds_solution(
    config: Config, sol: rounds.Solution, t_solve: float, t_compile: float
) -> Solution:
    """A `Solution` (method "rounds") from a `rounds.Solution`."""
    out = _team_solution(config, "rounds", sol, int(sol.rounds), t_solve, t_compile)
    out.stop_tests = stop_tests(config, "rounds", sol)
    out.presolve = Status(int(sol.presolve_status)).label
    return out


def _team_solution(config, method, sol, K, t_solve, t_compile, iterates=None) -> Solution:
    """A `Solution` from a team solver's solution (fields XL, UL, XA, UA, status, cost,
    max_violation, cable_length_error and a NamedTuple history) after K iterations."""
    history = {k: np.asarray(v)[:K] for k, v in sol.history._asdict().items()}
    out = _solution(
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
    out.inner_stops = tally(np.sum(history["inner_statuses"], axis=0))
    return out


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
