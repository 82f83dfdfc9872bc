"""RAL20 point-to-point scaling: L = 3 … 15 quadrotors carry the load 6 m, with ADMM and with the
joint AL-iLQR solve; solve time (median of repeats, after compilation), outer iterations,
success and cost per L, a log-scale plot of time against L like the paper's, a table.

    python experiments/ral20_scaling.py [--teams 3 6 9 12 15] [--repeats 3] [--out DIR]
    python experiments/ral20_scaling.py --quick     # L = 3, N = 26 (used by the tests)

Success means status "converged" (max violation ≤ constraint_tolerance; ADMM stops on the
violation alone, as the paper does: configs/overlays/ral20_paper_stop.toml, whose plans the
optimality certificate does not call stationary) and every local constraint of the exported
result within 1e-3. Compile time is reported apart; the paper's times are from a 16-core desktop.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics

import common

import jaxadmm
from jaxadmm.app import (
    verify,  # noqa: F401  (plots: the matplotlib backend)
)

CONFIG = common.CONFIGS / "ral20_p2p.toml"
PAPER = {  # RAL20, point-to-point: joint ("batch") and distributed parallel times [s]
    3: (1.52, 0.50),
    15: (41.2, 0.58),
}
QUICK = {"problem": {"knots": 26}, "solver": {"constraint_tolerance": 1e-3}}


def run(teams, methods, repeats, quick=None):
    """quick: quick-mode settings (a partial config) or None."""
    rows = []
    for L in teams:
        config = common.load(
            CONFIG,
            overlays=[common.RAL20_PAPER_STOP],
            overrides={("problem", "num_agents"): L},
            quick=quick,
        )
        for method in methods:
            sol = jaxadmm.solve(config, method)
            # each solve times its own run after compilation (block_until_ready)
            times = [sol.solve_time_s] + [
                jaxadmm.solve(config, method).solve_time_s for _ in range(repeats - 1)
            ]
            check = verify.check_limits(sol)
            rows.append(
                dict(
                    L=L,
                    method=method,
                    status=sol.status,
                    success=bool(sol.converged and check["ok"]),
                    outer=sol.outer_iterations,
                    cost=sol.cost,
                    violation=sol.max_violation,
                    solve_s=statistics.median(times),
                    compile_s=sol.compile_time_s,
                    worst_constraint=check["worst"],
                )
            )
            print(
                f"L={L:2d} {method:6s} {sol.status:14s} outer {sol.outer_iterations:3d} "
                f"cost {sol.cost:.4f} viol {sol.max_violation:.1e} "
                f"solve {sol.solve_time_s:.3f}s compile {sol.compile_time_s:.1f}s",
                flush=True,
            )
    return rows


def table(rows) -> str:
    header = [
        "L",
        "method",
        "status",
        "outer it.",
        "cost",
        "max viol.",
        "worst limit",
        "solve [s]",
        "compile [s]",
        "paper [s]",
    ]
    cells = []
    for r in rows:
        paper = PAPER.get(r["L"])
        ref = "" if paper is None else f"{paper[0] if r['method'] == 'joint' else paper[1]:g}"
        cells.append(
            [
                str(r["L"]),
                r["method"],
                r["status"],
                str(r["outer"]),
                f"{r['cost']:.4f}",
                f"{r['violation']:.1e}",
                f"{r['worst_constraint']:.1e}",
                f"{r['solve_s']:.3f}",
                f"{r['compile_s']:.1f}",
                ref,
            ]
        )
    return common.markdown_table(header, cells)


def figure(rows, path: pathlib.Path):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for method, marker in (("admm", "o"), ("joint", "s")):
        rs = [r for r in rows if r["method"] == method]
        if not rs:
            continue
        ok = [r for r in rs if r["success"]]
        ax.semilogy(
            [r["L"] for r in rs],
            [r["solve_s"] for r in rs],
            marker=marker,
            label=method,
            mfc="none",
        )
        ax.semilogy([r["L"] for r in ok], [r["solve_s"] for r in ok], marker, color="k", ms=3)
    ax.set_xlabel("quadrotors L")
    ax.set_ylabel("solve time [s] (log)")
    ax.set_title("RAL20 point-to-point (filled: success)")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--teams", type=int, nargs="+", default=list(range(3, 16)))
    ap.add_argument("--methods", nargs="+", default=["admm", "joint"])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", default="runs/ral20_scaling")
    ap.add_argument("--quick", action="store_true", help="L = 3, N = 26, one repeat")
    args = ap.parse_args(argv)
    if args.quick:
        rows = run([3], args.methods, 1, QUICK)
    else:
        rows = run(args.teams, args.methods, args.repeats)
    out = pathlib.Path(args.out)
    figure(rows, out / "time_vs_L.png")
    text = table(rows)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(text + "\n")
    print(text)
    return rows


if __name__ == "__main__":
    main()
