"""ADMM's starting point: no presolve, the load presolve and the team presolve on R19 B and C
(the tuned schedule, configs/overlays/r19_tuned.toml): cost against the joint solve, outer iterations, solve
time (median of repeats, after compilation), and robustness to perturbed initial controls
(K starts with Gaussian noise of σ on every initial control, the first unperturbed, one
vmapped solve per presolve mode).

    python experiments/presolve.py                 # B and C, σ = 0.02 and 0.5, K = 16
    python experiments/presolve.py --quick         # B only, one repeat, K = 2 starts with
                                                   # the team presolve only (the tests)
"""

from __future__ import annotations

import argparse

import common
import jax
import numpy as np

import jaxadmm
from jaxadmm.app import build
from jaxadmm.app import solve as solver
from jaxadmm.team import admm

common.enable_x64()
# the presolve of each mode, over the tuned schedule's (presolve_cost "load" when off: the
# schema's default)
MODES = {
    "none": {("solver", "presolve"): False, ("solver", "presolve_cost"): "load"},
    "load": {("solver", "presolve"): True, ("solver", "presolve_cost"): "load"},
    "team": {("solver", "presolve"): True, ("solver", "presolve_cost"): "team"},
}


def compiled_solver(config, batched: bool):
    team, data, guess = build.from_config(config)
    settings = solver.admm_settings(config)
    static = solver.admm_static(config, "admm")

    def one(UL0, UA0):
        return admm.solve(team, data, UL0, UA0, settings, **static)

    fn = jax.jit(jax.vmap(one) if batched else one)
    return fn, guess


def run(names, sigmas, starts: int, repeats: int, robust_modes=tuple(MODES)):
    rows, robust = [], []
    for name in names:
        # the joint optimum of the same (relaxed) problem the tuned schedule solves
        joint = jaxadmm.solve(common.load(name, (common.R19_RELAXED,)), "joint")
        for mode, presolve in MODES.items():
            config = common.load(name, common.SCHEDULES["tuned"], presolve)
            fn, guess = compiled_solver(config, batched=False)
            sol, compile_s, solve_s = common.first_and_median(fn, (guess.UL, guess.UA), repeats)
            rows.append(
                dict(
                    problem=name,
                    presolve=mode,
                    status=int(sol.status),
                    outer=int(sol.outer_iterations),
                    cost=float(sol.cost),
                    gap=float(sol.cost) / joint.cost - 1.0,
                    compile_s=compile_s,
                    solve_ms=solve_s * 1e3,
                )
            )
            if mode not in robust_modes:
                continue
            fn, _ = compiled_solver(config, batched=True)
            for sigma in sigmas:
                rng = np.random.default_rng(1)
                UL = np.asarray(guess.UL)[None] + sigma * rng.standard_normal(
                    (starts,) + guess.UL.shape
                )
                UA = np.asarray(guess.UA)[None] + sigma * rng.standard_normal(
                    (starts,) + guess.UA.shape
                )
                UL[0], UA[0] = guess.UL, guess.UA
                out = jax.block_until_ready(fn(UL, UA))
                ok = np.asarray(out.status) == 0
                cost = np.asarray(out.cost)[ok]
                robust.append(
                    dict(
                        problem=name,
                        presolve=mode,
                        sigma=sigma,
                        converged=int(ok.sum()),
                        starts=starts,
                        cost_min=float(cost.min()) if ok.any() else np.nan,
                        cost_max=float(cost.max()) if ok.any() else np.nan,
                    )
                )
    return rows, robust


def tables(rows, robust) -> str:
    starts = common.markdown_table(
        [
            "problem",
            "presolve",
            "status",
            "outer it.",
            "cost",
            "vs joint",
            "solve [ms]",
            "compile + first call [s]",
        ],
        [
            [
                r["problem"],
                r["presolve"],
                str(r["status"]),
                str(r["outer"]),
                f"{r['cost']:.6f}",
                f"{100 * r['gap']:+.3f} %",
                f"{r['solve_ms']:.1f}",
                f"{r['compile_s']:.1f}",
            ]
            for r in rows
        ],
    )
    perturbed = common.markdown_table(
        ["problem", "presolve", "σ [N]", "converged", "cost range"],
        [
            [
                r["problem"],
                r["presolve"],
                str(r["sigma"]),
                f"{r['converged']}/{r['starts']}",
                f"{r['cost_min']:.5f}-{r['cost_max']:.5f}",
            ]
            for r in robust
        ],
    )
    return starts + "\n\n" + perturbed


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="B only, 1 repeat, 2 starts (team only)")
    ap.add_argument("--starts", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    if args.quick:
        rows, robust = run(("r19_3di_3d",), (0.02,), 2, 1, robust_modes=("team",))
    else:
        rows, robust = run(("r19_3di_3d", "r19_3quad"), (0.02, 0.5), args.starts, args.repeats)
    print(tables(rows, robust))
    return rows, robust


if __name__ == "__main__":
    main()
