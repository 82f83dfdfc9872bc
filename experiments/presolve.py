"""ADMM's starting point: no presolve, the load presolve and the team presolve on R19 B and C
(tuned schedule of reproduce_r19.py): cost against the joint solve, outer iterations, solve
time (median of repeats, after compilation), and robustness to perturbed initial controls
(K starts with Gaussian noise of σ on every initial control, the first unperturbed, one
vmapped solve per presolve mode).

    python experiments/presolve.py                 # B and C, σ = 0.02 and 0.5, K = 16
    python experiments/presolve.py --quick         # B only, one repeat, K = 2 starts with
                                                   # the team presolve only (the tests)
"""

from __future__ import annotations

import argparse
import pathlib
import time

import jax
import numpy as np
from reproduce_r19 import COMMON, SCHEDULES

import jaxadmm
from jaxadmm.app import build
from jaxadmm.app import solve as solver
from jaxadmm.team import admm

ROOT = pathlib.Path(__file__).resolve().parents[1]
BASE = [s for s in SCHEDULES["tuned"] if "presolve" not in s]
MODES = {
    "none": ["solver.presolve=false"],
    "load": ["solver.presolve=true", "solver.presolve_cost=load"],
    "team": ["solver.presolve=true", "solver.presolve_cost=team"],
}


def compiled_solver(config, batched: bool):
    team, data, guess = build.from_config(config)
    settings = solver.admm_settings(config)
    static = solver.admm_static(config, "admm")

    def one(UL0, UA0):
        return admm.solve(team, data, UL0, UA0, settings, **static)

    fn = jax.jit(jax.vmap(one) if batched else one)
    return fn, guess


def timed(fn, args, repeats: int):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return out, compile_s, float(np.median(times))


def run(names, sigmas, starts: int, repeats: int, robust_modes=tuple(MODES)):
    rows, robust = [], []
    for name in names:
        path = ROOT / "configs" / f"{name}.toml"
        joint = jaxadmm.solve(jaxadmm.load_config(path), "joint")
        for mode, extra in MODES.items():
            config = jaxadmm.load_config(path, COMMON + BASE + extra)
            fn, guess = compiled_solver(config, batched=False)
            sol, compile_s, solve_s = timed(fn, (guess.UL, guess.UA), repeats)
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
    out = [
        "| problem | presolve | status | outer it. | cost | vs joint | solve [ms] "
        "| compile + first call [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        out.append(
            f"| {r['problem']} | {r['presolve']} | {r['status']} | {r['outer']} | "
            f"{r['cost']:.6f} | {100 * r['gap']:+.3f} % | {r['solve_ms']:.1f} | "
            f"{r['compile_s']:.1f} |"
        )
    out += ["", "| problem | presolve | σ [N] | converged | cost range |", "|---|---|---|---|---|"]
    for r in robust:
        out.append(
            f"| {r['problem']} | {r['presolve']} | {r['sigma']} | "
            f"{r['converged']}/{r['starts']} | {r['cost_min']:.5f}-{r['cost_max']:.5f} |"
        )
    return "\n".join(out)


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
