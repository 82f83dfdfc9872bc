"""Receding-horizon replanning in closed loop (`jaxadmm.mpc`): replan rate and quality.

For R19 C (the built-in default, 3 quadrotors) and the RAL20 doorway, each flown on the rigid
plant without disturbance, with the mpc defaults and with variants: the warm replans'
penalties grown by ×1.1 per outer iteration (the cold start's growth; the default is
`mpc.warm_penalty_scaling`), a fixed budget of outer iterations per replan, and cold replans
(no warm start). Per row: replans, converged replans, the median warm replan's solve time
after compilation and its rate, median outer iterations of the warm replans and of the same
problems solved cold (the cold reference, from the same measured states), the largest cost gap
of a converged warm replan over its cold solve, the load's final goal error closed loop and
open loop (the first plan flown blind), and the compile time of the run. The doorway replans
every 1 s (5 knots), which keeps its windows to a few lengths (one program each).

    python experiments/mpc_bench.py            # R19 C and the doorway (minutes)
    python experiments/mpc_bench.py --quick    # 3 replans of a small R19 B (tests)
    python experiments/mpc_bench.py --json rows.json
    python experiments/mpc_bench.py --case "R19 C" --variant defaults   # one row

The full run flies each case and variant in a child process of its own
(`common.child_json`): one process would map more compiled programs than the kernel allows.
"""

from __future__ import annotations

import argparse
import pathlib

import common
import numpy as np

import jaxadmm
from jaxadmm.app import cache
from jaxadmm.core.status import Status

CASES = {
    "R19 C": ("r19_3quad", {}),
    "RAL20 doorway": ("ral20_doorway", {("mpc", "period"): 1.0}),
}
VARIANTS = {
    "defaults": {},
    "warm growth 1.1": {("mpc", "warm_penalty_scaling"): 1.1},
    "budget 15": {("mpc", "replan"): "budget", ("mpc", "outer_iterations"): 15},
    "cold replans": {("mpc", "warm_start"): False},
}
SCRIPT = pathlib.Path(__file__).resolve()
QUICK_CASE = {
    "R19 B small": (
        "r19_3di_3d",
        {("problem", "knots"): 6, ("problem", "horizon"): 2.0, ("mpc", "steps"): 3},
    )
}
QUICK_OVERLAYS = (common.R19_RELAXED,)


def row(case, variant, cl) -> dict:
    warm = slice(1, None)
    converged = cl.status == Status.CONVERGED
    has_cold = cl.cold_status >= 0
    both = converged & has_cold & (cl.cold_status == Status.CONVERGED)
    gaps = (cl.cost[both] - cl.cold_cost[both]) / np.abs(cl.cold_cost[both])
    t = cl.solve_time[warm]
    median = float(np.median(t)) if len(t) else float("nan")
    return dict(
        case=case,
        variant=variant,
        replans=int(len(cl.status)),
        converged=int(np.sum(converged)),
        warm_ms=1e3 * median,
        rate_hz=1.0 / median if median > 0 else float("nan"),
        warm_outer=float(np.median(cl.outer_iterations[warm])) if len(t) else float("nan"),
        cold_outer=float(np.median(cl.cold_outer_iterations[has_cold]))
        if np.any(has_cold)
        else float("nan"),
        max_gap_pct=100 * float(np.max(gaps)) if len(gaps) else float("nan"),
        goal_error_m=cl.goal_error(),
        open_loop_goal_error_m=cl.goal_error(open_loop=True),
        compile_s=float(np.sum(cl.compile_time)),
        stop=cl.stop,
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", help="write the rows to this file")
    ap.add_argument("--case", choices=tuple(CASES), help="only this case")
    ap.add_argument("--variant", choices=tuple(VARIANTS), help="only this variant")
    args = ap.parse_args(argv)
    cache.enable_compilation_cache()
    cases = QUICK_CASE if args.quick else CASES
    overlays = QUICK_OVERLAYS if args.quick else ()
    runs = [(c, v) for c in cases for v in VARIANTS]
    if args.case or args.variant:
        runs = [(c, v) for c, v in runs if args.case in (None, c) and args.variant in (None, v)]
    in_process = args.quick or len(runs) == 1
    rows, failed = [], []
    for case, variant in runs:
        if in_process:
            name, overrides = cases[case]
            config = common.load(name, overlays, {**overrides, **VARIANTS[variant]})
            cl = jaxadmm.mpc(config, cold_reference=variant == "defaults")
            rows.append(row(case, variant, cl))
            print(rows[-1], flush=True)
        else:
            out, rc = common.child_json(SCRIPT, ["--case", case, "--variant", variant])
            if out is None:
                print(f"{case}, {variant}: the child process failed (exit status {rc})")
                failed.append(f"{case}, {variant}")
                continue
            rows += out
    header = [
        "case",
        "variant",
        "replans",
        "converged",
        "warm replan [ms]",
        "rate [Hz]",
        "warm outer it.",
        "cold outer it.",
        "max gap to cold [%]",
        "goal error [m]",
        "open loop [m]",
        "compile [s]",
    ]
    keys = [
        "case",
        "variant",
        "replans",
        "converged",
        "warm_ms",
        "rate_hz",
        "warm_outer",
        "cold_outer",
        "max_gap_pct",
        "goal_error_m",
        "open_loop_goal_error_m",
        "compile_s",
    ]
    fmt = lambda v: f"{v:.3g}" if isinstance(v, float) else str(v)
    print(common.markdown_table(header, [[fmt(r[k]) for k in keys] for r in rows]))
    if failed:
        print(f"No rows (the child process failed): {'; '.join(failed)}")
    if args.json:
        common.dump_rows(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
