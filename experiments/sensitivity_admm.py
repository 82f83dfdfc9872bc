"""Sensitivity-coordinated ADMM for the tension model without position copies: the variants
of the lever, run from the host one outer iteration at a time.

In the tension model each body's dynamics take the other cable ends' positions as inputs. The
ADMM subproblems hold those inputs fixed, so plain ADMM seeks a Nash point of the bodies: no
body accounts for how its motion changes the others' dynamics (`jaxadmm/team/copies.py`). Here
each body's subproblem gets the missing first-order term instead of copies: agent i adds

    g_iᵀ r_i + ½ s ‖r_i − r̄_i‖²,    g_i,k = ∂J_L / ∂w_i,k,

where J_L is the load's augmented-Lagrangian objective (its cost and the AL terms of its rows)
along the rollout of its controls, w_i,k the agent positions that enter the load's dynamics at
knot k, and r̄_i the agent's previous positions; the load adds h_kᵀ r_L,k + ½ s ‖r_L − r̄_L‖²
with h_k = Σ_i ∂J_i / ∂w_L,k (the agents' objectives through the load position in their
dynamics). At a fixed point r = r̄, the proximal term vanishes and each body's stationarity
includes the other bodies' sensitivity: the conditions of the team's optimum, not of a Nash
point. Both terms enter iLQR as one more residual √s (r − r̄ + g/s). The proximal weight s is
scaled with the largest penalty, s = s₀ μ_max / μ₀; the sensitivities can start after a number
of outer iterations and be relaxed (g ← g_prev + β (g − g_prev)), and either block's term
can be left out (`--terms agents`: only the agents get g; the load keeps its proximal term).

The package's default for these teams is the variant `--terms agents --start 40 --phi 1.05
--s 0.3`, compiled into ADMM's step (`jaxadmm/team/sensitivity.py`, `solver.coordination`);
this script shares its subproblem classes and keeps the variants around it (both terms, the
load's term, relaxation, other starts). The outer loop is ADMM's (load first, multipliers, the
geometric schedule with its hold, both stop tests); with the sensitivities off it reproduces
`admm.solve` without coordination, with the agents' term the package's coordinated solve (the
tests check both).

    python experiments/sensitivity_admm.py [--teams g03 g10 ...] [--s 0.3] [--phi 1.05]
        [--start 0] [--beta 1] [--terms both|agents|load] [--out FILE] [--json FILE]
    python experiments/sensitivity_admm.py --quick       # g03, 3 outer iterations (the tests)
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import platform

import common
import jax
import jax.numpy as jnp

from jaxadmm.app import build
from jaxadmm.app import solve as solver
from jaxadmm.core import ilqr, integrators
from jaxadmm.team import admm
from jaxadmm.team import model as tm
from jaxadmm.team import subproblems as sub
from jaxadmm.team.copies import model_controls
from jaxadmm.team.duals import (
    constraint_values,
    dual_residual,
    dual_scale,
    max_abs,
    max_violation,
    update_multipliers,
)
from jaxadmm.team.sensitivity import (
    CoordinatedAgent,
    InputsInDynamics,
    ProximalLoad,
    load_sensitivity,
)

common.enable_x64()

TENSION_TEAMS = ("g02", "g03", "g06", "g07", "g10", "g11")
QUICK_TEAM, QUICK_OUTER = "g03", 3


class CoordinatedLoad(ProximalLoad):
    """The load's subproblem plus the agents' sensitivity hᵀr_L + ½ s ‖r_L − r̄_L‖² (data:
    LoadData, H, R, s; the package's `ProximalLoad` with H in place of its zero)."""


@dataclasses.dataclass(frozen=True)
class AgentWithInputs(InputsInDynamics, sub.AgentSubproblem):
    """Agent i's AL problem whose dynamics take the load's position WL: (N, d) as input.
    data: (AgentData, WL)."""

    def dynamics(self, d, k, x, v):
        t, (base, WL) = self.team, d
        u, p = v[: t.agent.nu], base.body.params
        return integrators.discrete_step(t.agent, t.integrator, p, x, u, WL[k], base.body.dt)


def agents_sensitivity(team, data, XL, UL, XA_prev, lam, mu, UA):
    """h = ∂(Σ_i J_i)/∂WL at WL = the load's positions of XL: (N, nxL), J_i agent i's AL
    objective along the rollout of its controls UA[i]. -> (N, d)."""
    ad = sub._agent_data(team, data, XL, UL, XA_prev, lam, mu)
    P = AgentWithInputs(team)

    def total(WL):
        def one(d, x0, U):
            return ilqr.objective(P, (d, WL), ilqr.rollout(P, (d, WL), x0, U), U)

        return jnp.sum(jax.vmap(one)(ad, data.x0_agents, UA))

    return jax.grad(total)(XL[:, : team.dim])


TERMS = ("both", "agents", "load")  # which bodies get the other block's sensitivity


def make_step(
    team, settings: admm.Settings, inner_max: int, beta: float, start: int, on: bool, terms="both"
):
    """One outer iteration of load-first ADMM with the sensitivity terms (on=False: none;
    terms: "both", "agents" (only the agents get g, the load keeps its proximal term with
    h = 0) or "load" (only the load gets h)).

    step(data, it, H, G, i, s0) -> ((XL, UL, XA, UA, lam, mu), H, G, record): it the iterate
    (admm.Iterate's first six fields), H: (N, d), G: (b, N, d) the relaxed sensitivities of the
    last iteration, i: () outer iterations done, s0: () the proximal weight at the first
    penalty; record: (primal, dual, cost, converged)."""
    n = team.dim

    @jax.jit
    def step(data, it, H, G_prev, i, s0):
        XL, UL, XA, UA, lam, mu = it
        cap = jnp.where(i == 0, settings.inner_first_iterations, settings.inner_iterations)
        args = (settings, cap, inner_max)
        if not on:  # ADMM's own subproblems
            L = sub.solve_load(team, data, XA, UA, lam, mu, UL, *args)
            A = sub.solve_agents(team, data, L.X, L.U, XA, lam, mu, UA, *args, declined_step=True)
            G, H_new = G_prev, H
        else:
            active = (i >= start).astype(XL.dtype)
            on_load, on_agents = terms in ("both", "load"), terms in ("both", "agents")
            s = s0 * max_abs(mu) / settings.penalty_initial
            base = sub.LoadData(data.load, data.cable_length, XA, UA, data.env, lam, mu)
            dL = (base, H * active * on_load, XL[:, :n], s)
            P = CoordinatedLoad(team)
            L = ilqr.solve(P, dL, data.x0_load, UL, settings.inner, inner_max, cap)
            G = G_prev  # each block's sensitivity only where a body uses it
            if on_agents:
                G = load_sensitivity(team, data, XA, UA, lam, mu, L.U)
                G = jnp.where(i == 0, G, G_prev + beta * (G - G_prev))
            ad = sub._agent_data(team, data, L.X, L.U, XA, lam, mu)

            def one(d, g, r, x0, U0):
                P, dd = CoordinatedAgent(team), (d, g, r, s)
                sol = ilqr.solve(P, dd, x0, U0, settings.inner, inner_max, cap)
                return ilqr.take_declined_step(P, dd, sol)  # as ADMM's second block does

            A = jax.vmap(one)(ad, G * active * on_agents, XA[:, :, :n], data.x0_agents, UA)
            H_new = H
            if on_load:
                H_new = agents_sensitivity(team, data, L.X, L.U, XA, lam, mu, A.U)
                H_new = jnp.where(i == 0, H_new, H + beta * (H_new - H))
        c_half = constraint_values(team, data, L.X, L.U, XA, UA)
        c = constraint_values(team, data, L.X, L.U, A.X, A.U)
        primal, dual = max_violation(c), dual_residual(mu, c, c_half)
        lam = update_multipliers(lam, mu, c, settings.lambda_max)
        factor = jnp.where(i + 1 < settings.penalty_hold, 1.0, settings.penalty_scaling)
        mu = jax.tree.map(lambda m: jnp.minimum(m * factor, settings.penalty_max), mu)
        ul, ua = model_controls(team, L.U, A.U)
        cost = tm.team_cost(team, data, L.X, ul, A.X, ua)
        done = (primal <= settings.constraint_tolerance) & (
            dual <= settings.dual_tolerance * dual_scale(lam)
        )
        return (L.X, L.U, A.X, A.U, lam, mu), H_new, G, (primal, dual, cost, done)

    return step


def run(config, on=True, s0=0.3, phi=1.05, start=0, beta=1.0, terms="both", max_outer=None):
    """ADMM (load first) with or without the sensitivity terms on one config, penalty growth
    phi after the config's hold. -> dict(status, outer, cost, primal, dual, costs)."""
    if terms not in TERMS:
        raise ValueError(f"terms must be one of {TERMS}, not {terms!r}")
    with build.precision(config):
        team, data, guess = build.from_config(config)
        if team.cable_model != "tension" or team.position_copies:
            raise ValueError("the sensitivities replace the tension model's position copies")
        settings = solver.admm_settings(config)._replace(penalty_scaling=phi)
        if on:  # the coordination's own first penalty, as in the package
            settings = settings._replace(penalty_initial=settings.sensitivity_penalty_initial)
        max_outer = max_outer or config.solver["max_outer_iterations"]
        state = admm.init(
            team, data, guess.UL, guess.UA, settings, presolve=solver.presolve_mode(config)
        )
        it = tuple(state.state)[:6]
        inner_max = max(config.inner_caps("admm"))
        step = make_step(team, settings, inner_max, beta, start, on, terms)
        dtype = it[0].dtype
        H = jnp.zeros((it[0].shape[0], team.dim), dtype)
        G = jnp.zeros((team.num_agents, it[0].shape[0], team.dim), dtype)
        costs, status = [], "iteration cap"
        for i in range(max_outer):
            it, H, G, (primal, dual, cost, done) = step(
                data, it, H, G, jnp.int32(i), jnp.asarray(s0, dtype)
            )
            costs.append(float(cost))
            if not jnp.isfinite(cost):
                status = "non-finite"
                break
            if bool(done):
                status = "converged"
                break
        return dict(
            status=status,
            outer=i + 1,
            cost=costs[-1],
            primal=float(primal),
            dual=float(dual),
            costs=costs,
        )


def generated_config(key, quick=None):
    """(team name, config) of the generated team whose name starts with key."""
    team = next(t for t in common.generated_teams() if t.name.startswith(key))
    return team.name, common.load(team.base, overrides=team.overrides, quick=quick)


HEADER = ["team", "variant", "status", "outer it.", "cost", "max\\|c\\|", "gap to the joint solve"]


def _gap(r) -> str:
    if r["gap"] != r["gap"]:  # the joint solve did not converge (the quick mode's cap)
        return "–"
    return f"{100 * r['gap']:+.2f} %" if abs(r["gap"]) < 10 else f"{r['gap']:+.1e}×"


def _options(ap, a) -> str:
    """The command line's options that change the table (not --out, --json), as typed."""
    opts = [" --quick"] if a.quick else []
    for key in ("teams", "s", "phi", "start", "beta", "terms"):
        value = getattr(a, key)
        if value != ap.get_default(key):
            opts.append(f" --{key} " + (" ".join(value) if key == "teams" else str(value)))
    return "".join(opts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--teams", nargs="+", default=list(TENSION_TEAMS))
    ap.add_argument("--s", type=float, default=0.3, help="proximal weight s0 at the first penalty")
    ap.add_argument("--phi", type=float, default=1.05, help="penalty growth after the hold")
    ap.add_argument("--start", type=int, default=0, help="outer iteration of the first terms")
    ap.add_argument("--beta", type=float, default=1.0, help="relaxation of the sensitivities")
    ap.add_argument("--terms", choices=TERMS, default="both", help="which bodies get them")
    ap.add_argument("--quick", action="store_true", help=f"{QUICK_TEAM}, {QUICK_OUTER} outer it.")
    ap.add_argument("--out", help="write the Markdown report here")
    ap.add_argument("--json", help="write the rows as JSON here")
    a = ap.parse_args(argv)
    teams = [QUICK_TEAM] if a.quick else a.teams
    quick = {"solver": {"max_outer_iterations": QUICK_OUTER}} if a.quick else None
    import jaxadmm

    rows = []
    for key in teams:
        name, config = generated_config(key, quick)
        joint = jaxadmm.solve(config, "joint")
        for variant, kw in (
            ("ADMM without coordination, phi = 1.3", dict(on=False, phi=1.3)),
            (f"ADMM without coordination, phi = {a.phi}", dict(on=False, phi=a.phi)),
            (
                f"sensitivities ({a.terms}), s0 = {a.s}, phi = {a.phi}, start {a.start}, "
                f"beta {a.beta}",
                dict(on=True, s0=a.s, phi=a.phi, start=a.start, beta=a.beta, terms=a.terms),
            ),
        ):
            r = run(config, **kw)
            gap = r["cost"] / joint.cost - 1.0 if joint.converged else float("nan")
            rows.append(dict(team=name, variant=variant, joint_cost=joint.cost, gap=gap, **r))
            print(f"{name} | {variant}: {r['status']} {r['outer']} {r['cost']:.6g}", flush=True)
    cells = [
        [
            r["team"],
            r["variant"],
            r["status"],
            str(r["outer"]),
            f"{r['cost']:.6f}" if abs(r["cost"]) < 1e6 else f"{r['cost']:.1e}",
            f"{r['primal']:.1e}",
            _gap(r),
        ]
        for r in rows
    ]
    text = "\n".join(
        [
            "# Sensitivity-coordinated ADMM (tension model, no copies)",
            "",
            f"Command: `python experiments/sensitivity_admm.py{_options(ap, a)}`. "
            f"Date: {datetime.date.today().isoformat()}. Machine: {platform.machine()}, "
            f"Python {platform.python_version()}, float64, CPU.",
            "",
            common.markdown_table(HEADER, cells),
            "",
        ]
    )
    print(text)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text)
    common.dump_rows(a.json, rows)
    return rows


if __name__ == "__main__":
    main()
