"""One large team's agents spread over devices (solver.agent_devices: `jax.shard_map` over the
agent axis of the ADMM subproblems). ADMM solve time (`jaxadmm.team.admm.solve` compiled once,
then the median of the repeats) against one device, with the cost difference, for the RAL20
point-to-point team (quadrotors, tension cables) at several team sizes. The plans agree to
the rounding of the other batch width, which ill-conditioned subproblems can amplify (see
docs/notes.md; tests/test_agent_sharding.py checks the equality on a well-conditioned team).

On a CPU the devices are forced host devices (XLA_FLAGS=--xla_force_host_platform_device_count,
one child process per device count, since the count is fixed when JAX starts); they share the
machine's cores, so a CPU shows the overhead of the split more than its gain. On a machine
with several GPUs the same setting puts each share of the agents on its own GPU.

    python experiments/agent_sharding.py                    # 8 and 16 agents on 1, 2, 4 devices
    python experiments/agent_sharding.py --agents 16 32 --devices 1 2
    python experiments/agent_sharding.py --quick            # 4 agents on 1 and 2 (tests)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess

import common

CHILD = """
import json, statistics, sys, time
import jax
import jaxadmm
from jaxadmm.app import build
from jaxadmm.app import solve as solver
from jaxadmm.team import admm
agents, devices, outer, repeats = (int(a) for a in sys.argv[1:5])
cfg = jaxadmm.load_config(sys.argv[5], {
    ("problem", "num_agents"): agents,
    ("solver", "agent_devices"): devices,
    ("solver", "max_outer_iterations"): outer,
})
with build.precision(cfg):
    team, data, guess = build.from_config(cfg)
    settings = solver.admm_settings(cfg)
    static = dict(solver.admm_static(cfg, "admm"), agent_mesh=solver.agent_mesh(cfg))
    args = (data, guess.UL, guess.UA, settings)
    t0 = time.perf_counter()
    program = admm.solve.lower(team, *args, **static).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = jax.block_until_ready(program(*args))
        times.append(time.perf_counter() - t0)
print(json.dumps(dict(
    solve_s=statistics.median(times),
    compile_s=compile_s,
    outer=int(sol.outer_iterations),
    cost=float(sol.cost),
    status=int(sol.status),
)))
"""


def measure(agents: int, devices: int, outer: int, repeats: int) -> dict:
    """One child process with `devices` forced host devices. -> its row."""
    env = dict(
        os.environ,
        JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"),
        XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}",
        JAXADMM_NO_CACHE="1",
    )
    config = common.config_path("ral20_p2p")
    args = [str(a) for a in (agents, devices, outer, repeats, config)]
    proc = subprocess.run(
        [common.PYTHON, "-c", CHILD, *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=3600,
        cwd=common.ROOT,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"{agents} agents on {devices} devices: {proc.stderr[-2000:]}")
    return dict(agents=agents, devices=devices, **json.loads(proc.stdout.strip().splitlines()[-1]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, nargs="+", default=[8, 16])
    ap.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--outer", type=int, default=20, help="ADMM outer iterations per solve")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args(argv)
    if args.quick:
        args.agents, args.devices, args.outer, args.repeats = [4], [1, 2], 3, 1
    rows = []
    for b in args.agents:
        base = None
        for k in (k for k in args.devices if b % k == 0):
            r = measure(b, k, args.outer, args.repeats)
            base = base or r
            r["speedup"] = base["solve_s"] / r["solve_s"]
            r["cost_difference"] = r["cost"] - base["cost"]
            rows.append(r)
    header = [
        "agents",
        "devices",
        "outer it.",
        "solve [s]",
        "speed-up vs 1",
        "cost difference",
        "compile [s]",
    ]
    cells = [
        [
            str(r["agents"]),
            str(r["devices"]),
            str(r["outer"]),
            f"{r['solve_s']:.3f}",
            f"{r['speedup']:.2f}",
            f"{r['cost_difference']:+.1e}",
            f"{r['compile_s']:.1f}",
        ]
        for r in rows
    ]
    print(common.markdown_table(header, cells))
    if args.json:
        common.dump_rows(args.json, rows)
    return rows


if __name__ == "__main__":
    main()
