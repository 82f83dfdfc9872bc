"""Receding-horizon control in closed loop (`jaxadmm mpc`, `jaxadmm.mpc`): plan with ADMM,
fly the first controls on a plant (`team.plant`), measure, replan warm-started, repeat.

One step j, at knot t_j = j·s of the problem (s = mpc.period/dt knots per period):

1. measure: the plant's states, with Gaussian noise on the positions and linear velocities;
2. replan: ADMM over the window of K knots from t_j (`team.receding.window`; K =
   mpc.horizon_knots, or max(N − t_j, mpc.min_horizon_knots) with the shrinking horizon),
   warm-started from the previous plan shifted by s knots: its controls, its trajectories (the
   first subproblems see them, the measured state at knot 0), its multipliers, and its
   penalties times mpc.warm_penalty_scale (at least a cold start's initial penalties, row by
   row), growing by mpc.warm_penalty_scaling from the first outer iteration (no hold).
   The first step, and every step without warm starts, starts from the config's initial
   guess and presolve, with the config's own inner caps (`cold_config`). 'tolerance': to
   the stop tests under mpc.outer_iterations; 'budget': exactly mpc.outer_iterations (the
   status from the last iteration's tests). A replan that is not finite is not flown: the
   previous plan, shifted, is (status NONFINITE);
3. fly: the plan's first s controls on the plant, with the wind held over each knot interval
   (mean mpc.wind plus Ornstein-Uhlenbeck gusts per body and axis, seeded), a load of mass
   (1 + load_mass_error)·m_L and cables cable_length_error longer.

It stops when the load is within mpc.goal_tolerance of its goal (position), after mpc.steps
steps, or (shrinking) at the problem's end. The same disturbances are also flown open loop with
the first plan's controls (held at the last past its end), the reference a user compares to.
Each replan is one compiled program per window length (compiled once, timed apart from the
solve); the plant is one more. `run_scenarios` flies several disturbance seeds in lock step,
each replan and each period one call vmapped over them.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxadmm.app import build, cache
from jaxadmm.app.config import INNER_CAP_SENSITIVITY, NEWTON_RATIO_TENSION, Config, ConfigError
from jaxadmm.app.solve import admm_settings, admm_static
from jaxadmm.core.status import Status
from jaxadmm.team import admm, receding
from jaxadmm.team import model as tm
from jaxadmm.team import plant as pl
from jaxadmm.team.duals import coupling_penalty


@dataclasses.dataclass
class ClosedLoop:
    """A closed-loop run (NumPy arrays; T knots flown, S replans).

    times: (T+1,) s; load_states: (T+1, nxL), agent_states: (b, T+1, nx) the plant's states at
    the knots; load_controls: (T, nuL), agent_controls: (b, T, nu) the controls flown;
    tensions: (T, b) the cables' tensions at the start of each knot interval (rigid plant: the
    plant's; model plant: the planned ones); wind: (T, 1 + b, d) the winds (load first).
    Per replan: step_knot (S,) t_j; solve_time, compile_time (S,) s; outer_iterations (S,);
    status (S,) `Status` codes; fallback (S,) bool: the replan was not finite and the previous
    plan, shifted, was flown instead (its status NONFINITE); max_violation, dual_residual,
    dual_scale (the dual test's scale), max_penalty (the plan's largest penalty at its end),
    cost (S,); prediction_error (S,) m, the flown load's
    distance after the period from where that plan put it; tracking_error (S,) m, the
    flown load's distance at t_j from the first plan's load; cold_cost, cold_outer_iterations,
    cold_status (S,): the same problem solved cold (`run(..., cold_reference=True)`; NaN and
    -1 where not solved: the first replan, or without it); plans_load (S, K, nxL) and
    plans_agents (S, b, K, nx) the plans (NaN past a shorter window's end).
    open_loop_load, open_loop_agents: the same disturbances flown with the first plan's
    controls. stop: "goal", "steps" or "horizon". config: the Config.
    """

    times: np.ndarray
    load_states: np.ndarray
    agent_states: np.ndarray
    load_controls: np.ndarray
    agent_controls: np.ndarray
    tensions: np.ndarray
    wind: np.ndarray
    step_knot: np.ndarray
    solve_time: np.ndarray
    compile_time: np.ndarray
    outer_iterations: np.ndarray
    status: np.ndarray
    fallback: np.ndarray
    max_violation: np.ndarray
    dual_residual: np.ndarray
    dual_scale: np.ndarray
    max_penalty: np.ndarray
    cost: np.ndarray
    prediction_error: np.ndarray
    tracking_error: np.ndarray
    cold_cost: np.ndarray
    cold_outer_iterations: np.ndarray
    cold_status: np.ndarray
    plans_load: np.ndarray
    plans_agents: np.ndarray
    open_loop_load: np.ndarray
    open_loop_agents: np.ndarray
    stop: str
    config: Config

    def goal(self) -> np.ndarray:
        """The load's goal position (d,)."""
        d = self.load_states.shape[1] // 2
        return np.asarray(self.config.load_goal(start=self.load_states[0, :d]))

    def config_goal(self) -> list:
        """The load's goal position as a list (the interface `verify.check_limits` reads)."""
        return self.goal().tolist()

    def goal_error(self, open_loop: bool = False) -> float:
        """The load's final distance from its goal, m (open_loop: the open-loop flight's)."""
        X = self.open_loop_load if open_loop else self.load_states
        d = X.shape[1] // 2
        return float(np.linalg.norm(X[-1, :d] - self.goal()))

    def summary(self) -> dict:
        """The mpc_summary.json fields (`mpc_results.summary`)."""
        from jaxadmm.app import mpc_results

        return mpc_results.summary(self)


def knots_per_period(config: Config) -> int:
    """s: knot intervals per control period (config validated: a whole number)."""
    period = config.mpc["period"]
    return 1 if period is None else int(round(period / config.dt))


def default_steps(config: Config) -> int:
    """mpc.steps, or the problem's horizon in periods (twice it with a fixed horizon)."""
    m = config.mpc
    if m["steps"] is not None:
        return m["steps"]
    periods = math.ceil((config.problem["knots"] - 1) / knots_per_period(config))
    return periods if m["horizon"] == "shrinking" else 2 * periods


def plant_data(config: Config, data: tm.TeamData) -> pl.PlantData:
    """The flown team's numbers: the planner's, the load's mass and the cables changed by the
    mass and length errors of the mpc section."""
    m = config.mpc
    lp = data.load.params
    lp = lp._replace(mass=lp.mass * (1.0 + m["load_mass_error"]))
    dtype = data.cable_length.dtype
    return pl.PlantData(
        lp,
        data.agents.params,
        data.cable_length + jnp.asarray(m["cable_length_error"], dtype),
        jnp.asarray(config.dt, dtype),
        jnp.asarray(m["cable_stabilization"], dtype),
    )


def winds(config: Config, knots: int, scenario: int = 0) -> np.ndarray:
    """(knots, 1 + b, d) wind force on the load and each agent per knot interval: the mean plus
    Ornstein-Uhlenbeck gusts (stationary from the start), seeded by (mpc.seed, scenario)."""
    m, p = config.mpc, config.problem
    d, b = p["dim"], p["num_agents"]
    mean = np.zeros(d) if m["wind"] is None else np.asarray(m["wind"], float)
    rng = np.random.default_rng([m["seed"], 1, scenario])
    out = np.empty((knots, 1 + b, d))
    decay = math.exp(-config.dt / m["gust_time_constant"])
    gust = m["gust_std"] * rng.standard_normal((1 + b, d))
    for k in range(knots):
        out[k] = mean + gust
        gust = decay * gust + m["gust_std"] * math.sqrt(1 - decay**2) * rng.standard_normal(
            (1 + b, d)
        )
    return out


def measure(team: tm.Team, rng, config: Config, xl, xa):
    """The plant's states xl: (nxL,), xa: (b, nx) as measured: Gaussian noise of
    mpc.position_noise and mpc.velocity_noise on the positions and linear velocities."""
    m, d = config.mpc, team.dim
    out = []
    for x, body in ((np.array(xl), team.load), (np.array(xa), team.agent)):
        vs = body.velocity_start
        x[..., :d] += m["position_noise"] * rng.standard_normal(x[..., :d].shape)
        x[..., vs : vs + d] += m["velocity_noise"] * rng.standard_normal(x[..., :d].shape)
        out.append(x)
    return out


def replan_function(team: tm.Team, static: tuple, K: int, warm: bool):
    """fn(data (N knots), start, x0_load, x0_agents, UL, UA, lam, mu, shift, settings) ->
    admm.Solution over the window of K knots from `start` (warm: from the controls, multipliers
    and penalties of the previous plan shifted by `shift` knots; cold: from the controls'
    window at `start`, multipliers 0, the config's presolve)."""
    st = dict(static)

    def fn(data, start, xl0, xa0, XL, XA, UL, UA, lam, mu, shift, settings, mu_scale):
        d = receding.window(data, start, K, xl0, xa0)
        X0 = None
        if warm:
            UL0, UA0 = receding.shift_controls(UL, UA, shift, K)
            XL0, XA0 = receding.shift_states(XL, XA, shift, K)
            X0 = (XL0.at[0].set(d.x0_load), XA0.at[:, 0].set(d.x0_agents))
            mu = receding.shift_duals(mu, shift, K)
            floor = admm.initial_penalties(settings, mu, st.get("coordination", "none"))
            mu = jax.tree.map(lambda m, f: jnp.maximum(m * mu_scale, f), mu, floor)
            duals = (receding.shift_duals(lam, shift, K), mu)
            kw = dict(st, presolve="none")
        else:
            UL0, UA0 = receding.shift_controls(UL, UA, start, K)
            duals, kw = None, st
        return admm.solve(team, d, UL0, UA0, settings, duals=duals, X0=X0, **kw)

    return fn


@functools.lru_cache(maxsize=8)
def _flyer(team: tm.Team, plant: str, integrator: str, substeps: int, batched: bool = False):
    """jit: (pd, xl, xa, UL: (s, nuL), UA: (b, s, nu), W: (s, 1+b, d)) -> the plant's states
    after each of the s knot intervals (s, nxL), (s, b, nx) and the tensions (s, b);
    batched: every argument but pd with a leading scenario axis (vmapped)."""

    def run(pd, xl, xa, UL, UA, W):
        def one(z, inp):
            ul, ua, w = inp
            xl, xa, g = pl.fly(team, pd, *z, ul, ua, w[0], w[1:], plant, integrator, substeps)
            return (xl, xa), (xl, xa, g)

        _, (XL, XA, G) = jax.lax.scan(one, (xl, xa), (UL, jnp.swapaxes(UA, 0, 1), W))
        return XL, XA, G

    return jax.jit(jax.vmap(run, in_axes=(None, 0, 0, 0, 0, 0)) if batched else run)


def cold_config(config: Config) -> Config:
    """The config the closed loop's cold solves run with (the first plan, cold replans, the
    cold references): `config`, where the Newton rows' ratio is automatic
    (solver.newton_penalty_ratio 0), with NEWTON_RATIO_TENSION on either cable model, where
    the distance rows' ratio is automatic (solver.distance_penalty_ratio 0), with 1 on
    either cable model, and with the config's own inner caps. A cold start holds its
    penalties, where plain ADMM's inexact inner solves converge as in `jaxadmm solve`; the
    first plan's penalties and multipliers start the first warm replan, and with the force
    model's stiffer Newton rows they slow the warm replans (the closed loop was measured with
    uniform distance rows)."""
    s = config.solver
    pinned = {}
    if s["newton_penalty_ratio"] == 0:
        pinned["newton_penalty_ratio"] = NEWTON_RATIO_TENSION
    if s["distance_penalty_ratio"] == 0:
        pinned["distance_penalty_ratio"] = 1.0
    return config.replace(solver=pinned) if pinned else config


def replan_config(config: Config) -> Config:
    """The config the closed loop's warm replans run with: `cold_config(config)` (its Newton
    ratio), where the inner caps are automatic (solver.inner_max_iterations 0) with the caps
    of solved subproblems (INNER_CAP_SENSITIVITY in every outer iteration) under either
    coordination. A warm replan starts at the previous plan's penalties (floored at a
    cold start's) with no hold: there plain ADMM's inexact inner solves let the loop diverge,
    and the force model's stiffer Newton rows, chosen for a cold start's hold, pin the blocks
    to the shifted plan and cost the closed loop its precision."""
    config = cold_config(config)
    if config.solver["inner_max_iterations"] == 0:
        return config.replace(solver={"inner_max_iterations": INNER_CAP_SENSITIVITY})
    return config


def replan_static(config: Config, warm: bool) -> tuple:
    """The static arguments of a replan's `admm.solve` (sorted items): the config's, the
    order of its method (admm-parallel: agents first; every other method: ADMM load first),
    mpc.outer_iterations for the warm replans."""
    s = dict(admm_static(config, config.admm_method))
    if warm:
        s["max_outer_iterations"] = config.mpc["outer_iterations"]
    s["store_iterates"] = False
    return tuple(sorted(s.items()))


def check(config: Config) -> None:
    """The options the closed loop cannot run with, as a ConfigError naming the field."""
    if config.solver["agent_devices"] != 1:
        raise ConfigError(
            f"{config.source}: solver.agent_devices: the closed loop replans on one device; "
            f"set 1, got {config.solver['agent_devices']}"
        )


def _checked_steps(config: Config, steps: int | None) -> int:
    """`check`, then the steps to fly (steps, or `default_steps`); ConfigError below 1."""
    check(config)
    steps = default_steps(config) if steps is None else steps
    if steps < 1:
        raise ConfigError(f"{config.source}: mpc.steps: must be at least 1, got {steps}")
    return steps


def run(
    config: Config, steps: int | None = None, progress=None, cold_reference: bool = False
) -> ClosedLoop:
    """The closed loop of `config` (module docstring). steps: overrides mpc.steps. progress:
    None or fn(step, dict of the step's knot, status, solve_time, outer) after every step.
    cold_reference: also solve every warm replan's problem cold (from the config's guess and
    presolve, from the same measured state; not flown), for the cold_* fields."""
    steps = _checked_steps(config, steps)
    with build.precision(config):
        return _run(config, steps, progress, cold_reference, 1)[0]


def run_scenarios(config: Config, scenarios: int, steps: int | None = None, progress=None):
    """`scenarios` closed loops of `config` at once, each with its own gusts and noise (seeds
    (mpc.seed, i)), in lock step: every replan one call vmapped over the scenarios, every
    period one vmapped plant call. -> list of ClosedLoop (their solve_time: the vmapped
    call's, shared). A scenario at its goal flies on until every one is (or the loop ends);
    its stop is then "goal"."""
    if scenarios < 1:
        raise ConfigError(f"{config.source}: scenarios: must be at least 1, got {scenarios}")
    steps = _checked_steps(config, steps)
    with build.precision(config):
        return _run(config, steps, progress, False, scenarios)


_PROGRAMS: dict = {}  # the replan programs of this process, across runs (most recent last)
_PROGRAMS_HELD = 64


def _signature(args) -> tuple:
    leaves, tree = jax.tree.flatten(args)
    return str(tree), tuple((np.shape(x), str(getattr(x, "dtype", type(x)))) for x in leaves)


def _compiled(programs: dict, team, static, K, warm, args, S: int = 1):
    """The replan program for (K, warm), the previous plan's length and S scenarios (S > 1:
    vmapped over the states, plans and duals, the problem data shared), compiled on first use
    through `cache.compiled` (the exported and XLA caches when on) and held for later runs of
    this process. -> (program, seconds compiling now: 0 when held)."""
    prev = None if args[4] is None else tuple(args[4].shape)
    name = f"mpc.replan|{team!r}|{static!r}|K={K}|warm={warm}|prev={prev}|S={S}"
    key = (name, _signature(args))
    if key in programs:
        return programs[key], 0.0
    if key in _PROGRAMS:
        programs[key] = _PROGRAMS[key]
        return programs[key], 0.0
    fn = replan_function(team, static, K, warm)
    if S > 1:
        own = 0 if warm else None
        fn = jax.vmap(
            fn, in_axes=(None, None, 0, 0, own, own, own, own, own, own, None, None, None)
        )
    c = cache.compiled(name, fn, args)
    programs[key] = _PROGRAMS[key] = c
    while len(_PROGRAMS) > _PROGRAMS_HELD:
        _PROGRAMS.pop(next(iter(_PROGRAMS)))
    return c, c.trace_s + c.compile_s


def _stack(trees):
    """A list of S pytrees as one with a leading S."""
    return jax.tree.map(lambda *a: np.stack(a), *trees)


def _split(S: int, tree) -> list:
    """A pytree with a leading S as a list of S (S = 1: the unbatched tree itself)."""
    if S == 1:
        return [tree]
    return [jax.tree.map(lambda a, i=i: a[i], tree) for i in range(S)]


def _run(config: Config, steps: int, progress, cold_reference: bool, S: int) -> list:
    """The closed loops of S scenarios in lock step (S = 1: unbatched programs). -> list."""
    # cold solves (the first plan, cold replans, the cold references) with cold_config's
    # settings, warm replans with replan_config's
    settings = admm_settings(cold_config(config))
    config = replan_config(config)
    m, p = config.mpc, config.problem
    team, data, guess = build.from_config(config)
    N, s = p["knots"], knots_per_period(config)
    shrinking = m["horizon"] == "shrinking"
    K_fixed = m["horizon_knots"] or N
    K_min = m["min_horizon_knots"]
    statics = {w: replan_static(config, w) for w in (False, True)}
    # warm replans: the penalties of the previous plan times warm_penalty_scale, growing by
    # warm_penalty_scaling at once (no hold); 'budget': no early stop (the status from the
    # last iteration's tests)
    settings_warm = admm_settings(config)._replace(
        penalty_hold=0, penalty_scaling=m["warm_penalty_scaling"]
    )
    if m["replan"] == "budget":
        settings_warm = settings_warm._replace(constraint_tolerance=-1.0)
    scale = jnp.asarray(m["warm_penalty_scale"], data.x0_load.dtype)
    pd = plant_data(config, data)
    fly = _flyer(team, m["plant"], m["plant_integrator"], m["substeps"], S > 1)
    W = np.stack([winds(config, steps * s, i) for i in range(S)])
    rngs = [np.random.default_rng([m["seed"], 2, i]) for i in range(S)]
    d, goal = team.dim, np.asarray(config.load_goal())
    batch = (lambda trees: _stack(trees)) if S > 1 else (lambda trees: trees[0])
    split = functools.partial(_split, S)

    xl = [np.asarray(data.x0_load)] * S
    xa = [np.asarray(data.x0_agents)] * S
    runs = [dict(XL=[xl[i]], XA=[xa[i]], UL=[], UA=[], G=[], rec={}) for i in range(S)]
    programs: dict = {}
    prev = first = None
    reached = np.zeros(S, bool)
    stop = "steps"
    t = 0
    for j in range(steps):
        if shrinking and t >= N - 1:
            stop = "horizon"
            break
        K = max(N - t, K_min) if shrinking else K_fixed
        n = min(s, K - 1)
        if t + n > W.shape[1]:
            break
        warm = prev is not None and m["warm_start"]
        measured = [measure(team, rngs[i], config, xl[i], xa[i]) for i in range(S)]
        mxl, mxa = batch([x[0] for x in measured]), batch([x[1] for x in measured])
        if warm:
            P = batch(prev)
            plan = (P.XL, P.XA, P.UL, P.UA, P.lam, P.mu)
        else:
            plan = (None, None, guess.UL, guess.UA, None, None)
        args = (data, jnp.int32(t), mxl, mxa, *plan, jnp.int32(s))
        args = (*args, settings_warm if warm else settings, scale)
        program, t_compile = _compiled(programs, team, statics[warm], K, warm, args, S)
        t0 = time.perf_counter()
        sols = jax.block_until_ready(program(*args))
        t_solve = time.perf_counter() - t0
        sols = split(jax.tree.map(np.asarray, sols))
        colds = [None] * S
        if cold_reference and warm:
            cargs = (*args[:4], None, None, guess.UL, guess.UA, None, None, args[10], settings)
            cprog, _ = _compiled(programs, team, statics[False], K, False, (*cargs, scale), S)
            colds = split(jax.tree.map(np.asarray, cprog(*cargs, scale)))
        fallback = [not _finite(sol) and prev is not None for sol in sols]
        sols = [_shifted(prev[i], s, K) if fallback[i] else sols[i] for i in range(S)]
        if first is None:
            first = sols
        P = batch(sols)
        XLf, XAf, G = jax.tree.map(
            np.asarray,
            fly(pd, batch(xl), batch(xa), *_first_controls(P, n, S), batch(list(W[:, t : t + n]))),
        )
        XLf, XAf, G = (split(a) for a in (XLf, XAf, G))
        for i, sol in enumerate(sols):
            r = runs[i]
            status = int(Status.NONFINITE) if fallback[i] else int(sol.status)
            if m["replan"] == "budget" and warm and not fallback[i]:
                status = _budget_status(config, sol)
            ref = first[i].XL[min(t, first[i].XL.shape[0] - 1), :d]
            cold = colds[i]
            for key, v in (
                ("knot", t),
                ("solve", t_solve),
                ("compile", t_compile),
                ("outer", int(sol.outer_iterations)),
                ("status", status),
                ("fallback", fallback[i]),
                ("viol", float(sol.max_violation)),
                ("dual", float(sol.dual_residual)),
                ("scale", float(sol.dual_scale)),
                ("penalty", float(coupling_penalty(sol.mu))),
                ("cost", float(sol.cost)),
                ("pred", float(np.linalg.norm(XLf[i][-1, :d] - sol.XL[n, :d]))),
                ("track", float(np.linalg.norm(xl[i][:d] - ref))),
                ("cold_cost", np.nan if cold is None else float(cold.cost)),
                ("cold_outer", -1 if cold is None else int(cold.outer_iterations)),
                ("cold_status", -1 if cold is None else int(cold.status)),
                ("plans_l", _pad(sol.XL, N, 0)),
                ("plans_a", _pad(sol.XA, N, 1)),
            ):
                r["rec"].setdefault(key, []).append(v)
            r["XL"] += list(XLf[i])
            r["XA"] += list(XAf[i])
            r["UL"] += list(sol.UL[:n])
            r["UA"] += list(np.swapaxes(sol.UA[:, :n], 0, 1))
            r["G"] += list(G[i])
            xl[i], xa[i] = XLf[i][-1], XAf[i][-1]
            reached[i] |= np.linalg.norm(xl[i][:d] - goal) <= m["goal_tolerance"]
        t += n
        prev = sols
        if progress is not None:
            r = runs[0]["rec"]
            progress(
                j, dict(knot=t, status=r["status"][-1], solve_time=t_solve, outer=r["outer"][-1])
            )
        if np.all(reached):
            stop = "goal"
            break
    if shrinking and t >= N - 1 and stop == "steps":
        stop = "horizon"  # the last step reached the problem's end
    T = len(runs[0]["UL"])
    out = []
    for i, r in enumerate(runs):
        OL_l, OL_a = _open_loop(team, m, pd, data, first[i], W[i, :T], T)
        out.append(_closed_loop(config, r, W[i, :T], T, OL_l, OL_a, "goal" if reached[i] else stop))
    return out


def _first_controls(P, n: int, S: int):
    """The first n controls of the plans P (leading S when S > 1)."""
    if S > 1:
        return P.UL[:, :n], P.UA[:, :, :n]
    return P.UL[:n], P.UA[:, :n]


def _closed_loop(config, r, W, T, OL_l, OL_a, stop) -> ClosedLoop:
    rec = {k: np.array(v) for k, v in r["rec"].items()}
    return ClosedLoop(
        times=config.dt * np.arange(T + 1),
        load_states=np.stack(r["XL"]),
        agent_states=np.swapaxes(np.stack(r["XA"]), 0, 1),
        load_controls=np.stack(r["UL"]),
        agent_controls=np.swapaxes(np.stack(r["UA"]), 0, 1),
        tensions=np.stack(r["G"]),
        wind=W,
        step_knot=rec["knot"],
        solve_time=rec["solve"],
        compile_time=rec["compile"],
        outer_iterations=rec["outer"],
        status=rec["status"],
        fallback=rec["fallback"].astype(bool),
        max_violation=rec["viol"],
        dual_residual=rec["dual"],
        dual_scale=rec["scale"],
        max_penalty=rec["penalty"],
        cost=rec["cost"],
        prediction_error=rec["pred"],
        tracking_error=rec["track"],
        cold_cost=rec["cold_cost"],
        cold_outer_iterations=rec["cold_outer"],
        cold_status=rec["cold_status"],
        plans_load=rec["plans_l"],
        plans_agents=rec["plans_a"],
        open_loop_load=OL_l,
        open_loop_agents=OL_a,
        stop=stop,
        config=config,
    )


def _finite(sol) -> bool:
    """Whether a plan's trajectories, controls and multipliers are all finite."""
    parts = (sol.XL, sol.XA, sol.UL, sol.UA, *jax.tree.leaves(sol.lam))
    return all(bool(np.all(np.isfinite(a))) for a in parts)


def _shifted(sol, s: int, K: int):
    """The plan `sol` s knots later over K knots (trajectories, controls, duals; its numbers
    otherwise kept): what is flown when a replan fails."""
    XL, XA = receding.shift_states(sol.XL, sol.XA, s, K)
    UL, UA = receding.shift_controls(sol.UL, sol.UA, s, K)
    lam, mu = (receding.shift_duals(x, s, K) for x in (sol.lam, sol.mu))
    out = sol._replace(XL=XL, XA=XA, UL=UL, UA=UA, lam=lam, mu=mu)
    return jax.tree.map(np.asarray, out)


def _budget_status(config: Config, sol) -> int:
    """With a fixed budget the stop tests are recorded, not applied: CONVERGED when the last
    outer iteration passed both (primal and dual, as ADMM's own test), else MAX_ITERATIONS
    (NONFINITE kept)."""
    if int(sol.status) == Status.NONFINITE:
        return int(Status.NONFINITE)
    s = config.solver
    ok = sol.primal_residual <= s["constraint_tolerance"] and sol.dual_residual <= s[
        "dual_tolerance"
    ] * float(sol.dual_scale)
    return int(Status.CONVERGED if ok else Status.MAX_ITERATIONS)


def _pad(X, N, axis):
    """X padded with NaN to N knots along axis."""
    n = X.shape[axis]
    if n == N:
        return X
    width = [(0, 0)] * X.ndim
    width[axis] = (0, N - n)
    return np.pad(X.astype(float), width, constant_values=np.nan)


def _open_loop(team, m, pd, data, plan, W, T):
    """The plant flown T knots with the first plan's controls (the last held past its end)."""
    fly = _flyer(team, m["plant"], m["plant_integrator"], m["substeps"])
    idx = np.minimum(np.arange(T), plan.UL.shape[0] - 1)
    XL, XA, _ = jax.tree.map(
        np.asarray,
        fly(pd, data.x0_load, data.x0_agents, plan.UL[idx], plan.UA[:, idx], jnp.asarray(W)),
    )
    XL = np.concatenate([np.asarray(data.x0_load)[None], XL])
    XA = np.concatenate([np.asarray(data.x0_agents)[:, None], np.swapaxes(XA, 0, 1)], axis=1)
    return XL, XA
