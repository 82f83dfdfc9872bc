"""Command line: `jaxadmm solve [CONFIG] ...`, `jaxadmm batch [CONFIG] --num M ...`,
`jaxadmm mpc [CONFIG] ...` and `jaxadmm view RUN_DIR ...`.

Exit codes: 0 converged (mpc: the load reached its goal; or viewer closed), 1 solved but not
converged (the result is still saved, marked with its status; mpc: the goal was not reached),
2 bad input (one line on stderr, no traceback, nothing written: the config, the overrides and
the output directory are all checked before anything is compiled) or results that could not
be written.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys


def _error(msg: str) -> int:
    print(f"jaxadmm: error: {' '.join(str(msg).split())}", file=sys.stderr)
    return 2


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2, no usage dump
        _error(message)
        raise SystemExit(2)


def _config_options(parser) -> None:
    """--overlay FILE and --set SECTION.KEY=VALUE (both repeatable; overlays first)."""
    parser.add_argument(
        "--overlay",
        action="append",
        default=[],
        metavar="FILE.toml",
        help="a settings overlay (a partial config) applied before --set (repeatable, in order)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a config value (repeatable)",
    )


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="jaxadmm",
        description="Distributed trajectory optimization for "
        "cooperative transport of cable-suspended loads.",
    )
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    s = sub.add_parser(
        "solve", help="solve a team problem (default: the built-in 3-quadrotor experiment)"
    )
    s.add_argument("config", nargs="?", help="TOML config (default: built-in r19_3quad)")
    s.add_argument("--method", choices=("admm", "admm-parallel", "joint", "rounds"))
    s.add_argument("--out", help="output directory (default runs/<config name>/)")
    _config_options(s)
    s.add_argument("--force", action="store_true", help="overwrite existing results")
    s.add_argument("--view", action="store_true", help="show the solve live in the viewer")
    s.add_argument("--quiet", action="store_true", help="no per-iteration lines")
    b = sub.add_parser(
        "batch",
        help="solve M sampled formations ([batch] ranges) with one "
        "compiled, vmapped solve, sharded over the devices",
    )
    b.add_argument("config", nargs="?", help="TOML config (default: built-in r19_3quad)")
    b.add_argument("--num", type=int, required=True, metavar="M", help="number of problems")
    b.add_argument("--seed", type=int, help="sampler seed (default batch.seed)")
    b.add_argument("--out", help="output directory (default runs/<config name>_batch/)")
    b.add_argument(
        "--devices",
        type=int,
        metavar="K",
        help="shard over the first K devices (default all of jax.devices())",
    )
    b.add_argument(
        "--chunk",
        type=int,
        metavar="C",
        help="problems per compiled call (default batch.chunk_size, 64)",
    )
    b.add_argument("--method", choices=("admm", "admm-parallel"))
    b.add_argument(
        "--processes",
        type=int,
        default=1,
        metavar="K",
        help="run as K processes with JAX's distributed runtime, the problems sharded over "
        "all of their devices (alone: K local processes; with --process-id on each host)",
    )
    b.add_argument(
        "--process-id",
        type=int,
        metavar="I",
        help="this process's index (0..K-1) in a group started by hand (several hosts)",
    )
    b.add_argument(
        "--coordinator", metavar="HOST:PORT", help="process 0's address (with --process-id)"
    )
    b.add_argument(
        "--coordinator-timeout",
        type=float,
        default=60.0,
        metavar="S",
        help="seconds to wait for the coordinator (default 60)",
    )
    _config_options(b)
    b.add_argument("--force", action="store_true", help="overwrite an existing batch")
    b.add_argument("--quiet", action="store_true", help="no progress bar")
    m = sub.add_parser(
        "mpc",
        help="fly the problem in closed loop: replan with warm-started ADMM every period, "
        "on a simulated plant with the [mpc] section's disturbances",
    )
    m.add_argument("config", nargs="?", help="TOML config (default: built-in r19_3quad)")
    m.add_argument("--steps", type=int, metavar="S", help="control periods at most (mpc.steps)")
    m.add_argument(
        "--scenarios",
        type=int,
        default=1,
        metavar="M",
        help="fly M disturbance seeds at once, vmapped (default 1)",
    )
    m.add_argument("--out", help="output directory (default runs/<config name>_mpc/)")
    _config_options(m)
    m.add_argument("--force", action="store_true", help="overwrite an existing closed loop")
    m.add_argument("--quiet", action="store_true", help="no per-replan lines")
    v = sub.add_parser("view", help="serve the 3-D viewer of a run or batch directory")
    v.add_argument("run_dir")
    v.add_argument("--host", default="127.0.0.1")
    v.add_argument("--port", type=int, default=8080)
    v.add_argument("--export", metavar="FILE.html", help="write a self-contained HTML file")
    return p


def print_history(sol) -> None:
    """One line per outer iteration from the solve's history."""
    h = sol.history
    for i in range(sol.outer_iterations):
        extra = ""
        if "dual_residual" in h:
            extra = f"  dual {h['dual_residual'][i]:.3e}  penalty {h['penalty'][i]:.1e}"
        elif "agent_motion" in h:
            extra = f"  agents moved {h['agent_motion'][i]:.3e}"
        print(
            f"  outer {i + 1:3d}  max|c| {h['max_violation'][i]:.3e}  cost {h['cost'][i]:.6f}"
            f"{extra}",
            flush=True,
        )


def stop_line(tests: dict) -> str:
    """One line with the stop tests that define "converged" (summary.json's "stop_tests")."""
    items = [
        f"{name} {t['value']:.2e} {'<=' if t['passed'] else '>'} {t['tolerance']:.2e}"
        f" ({'passed' if t['passed'] else 'failed'})"
        for name, t in tests.items()
    ]
    return "stop tests: " + "; ".join(items)


def inner_line(stops: dict, caps: list | None = None) -> str:
    """One line with how the inner solves ended (summary.json's "inner_stops") and, for ADMM,
    their caps (summary.json's "inner_caps": every outer iteration, the first)."""
    items = ", ".join(f"{label} {n}" for label, n in stops.items()) or "none"
    capped = f" (caps {caps[0]}, first outer iteration {caps[1]})" if caps else ""
    return f"inner solves{capped}: {items}"


def retry_line(retry: dict) -> str:
    """One line with ADMM's second solve (summary.json's "retry", `solve.with_retry`)."""
    a, b = retry["first"], retry["retry"]
    return (
        f"retry: the first solve ended {a['status']} after {a['outer_iterations']} outer "
        f"iterations (max|c| {a['max_violation']:.2e}); from the {retry['agent_start']!r} "
        f"start: {b['status']} after {b['outer_iterations']} (max|c| "
        f"{b['max_violation']:.2e}); kept the {'second' if retry['kept'] == 'retry' else 'first'}"
    )


def optimality_line(test: dict | None) -> str:
    """One line with the plan's first-order certificate (summary.json's "optimality")."""
    if test is None:
        return "first-order optimality: not computed"
    if math.isnan(test["value"]):  # a non-finite plan
        return "first-order optimality: not computed (the plan is not finite)"
    verdict = "stationary" if test["passed"] else "NOT stationary"
    return (
        f"first-order optimality: relative stationarity {test['value']:.2e}"
        f" {'<=' if test['passed'] else '>'} {test['tolerance']:.2e} ({verdict}; "
        f"{test['active_rows']} active rows, least-squares multipliers)"
    )


def cable_line(cables: dict) -> str:
    """One line on whether the plan's cables can be flown (summary.json's "cables")."""
    pull, ratio = cables["min_tension_n"], cables["max_off_axis_ratio"]
    off, mismatch = cables["max_off_axis_n"], cables["max_end_mismatch_n"]
    measured = (
        f"least pull {pull:.3g} N; off-axis force up to {off:.3g} N, {ratio:.3g}x the pull; "
        f"ends differ by up to {mismatch:.3g} N"
    )
    if cables.get("relaxed"):
        return f'cables: relaxed cable forces (problem.cable_direction = "free"): not flyable ({measured})'
    if cables["realizable"]:
        return f"cables: every cable pulls along itself (least tension {pull:.3g} N)"
    return f"cables: not flyable ({measured})"


def cmd_solve(args) -> int:
    from jaxadmm.app import results as io
    from jaxadmm.app.cache import enable_compilation_cache
    from jaxadmm.app.config import ConfigError, load_config
    from jaxadmm.app.solve import solve

    try:
        config = load_config(args.config, args.set, args.overlay)
        method = args.method or config.solver["method"]
        out = pathlib.Path(args.out) if args.out else pathlib.Path("runs") / config.name
        io.check_writable(out, args.force)
    except (ConfigError, io.OutputExistsError) as e:
        return _error(str(e))
    cache = enable_compilation_cache()
    live = progress = None
    if args.view and method != "joint":
        # live updates come from a host callback compiled into the loop; only --view pays for it
        from jaxadmm.viewer import LiveView

        live = LiveView(dt=config.dt)

        def progress(i, violation, dual, cost, penalty, XL, XA):
            live.update(int(i), XL, XA, float(violation), float(cost))

    print(
        f"jaxadmm solve: {config.name} ({config.problem['num_agents']} "
        f"{config.problem['agent']}s, {config.problem['cable_model']} model, N = "
        f"{config.problem['knots']}), method {method}",
        flush=True,
    )
    print(f"  compiling (persistent cache: {cache or 'off'}) and solving ...", flush=True)
    sol = solve(config, method, progress=progress)
    if not args.quiet:
        print_history(sol)
    try:
        io.save(sol, out, force=args.force)
    except (OSError, io.OutputExistsError) as e:  # e.g. the disk filled up, or a race
        if live is not None:
            live.close()
        return _error(f"{out}: cannot write results: {e}")
    summary = sol.summary()
    print(
        f"  status {sol.status}; outer iterations {sol.outer_iterations}; cost {sol.cost:.6f};"
        f" max|c| {sol.max_violation:.2e}; cable length error {sol.max_cable_length_error_m:.2e}"
        f" m\n  compile {sol.compile_time_s:.2f} s, solve {sol.solve_time_s * 1e3:.1f} ms"
        f"\n  {stop_line(sol.stop_tests)}"
        f"\n  {inner_line(sol.inner_stops, summary['inner_caps'])}"
        f"\n  {optimality_line(sol.optimality)}"
        + (f"\n  {retry_line(sol.retry)}" if sol.retry else "")
        + f"\n  {cable_line(summary['cables'])}"
        f"\n  wrote {out}/ (result.npz, summary.json, trajectories.png, violation.png)",
        flush=True,
    )
    if live is not None:
        print("  live view stays open; Ctrl-C to stop", flush=True)
        try:
            import time

            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            live.close()
    return 0 if sol.converged else 1


def cmd_batch(args) -> int:
    """Exit 0 when every problem converged, 1 otherwise (still written), 2 on bad input (one
    line; everything, every sampled problem included, is checked before compiling)."""
    import jax

    from jaxadmm.app import batch
    from jaxadmm.app import results as io
    from jaxadmm.app.cache import enable_compilation_cache
    from jaxadmm.app.config import ConfigError, load_config

    try:
        config = load_config(args.config, args.set, args.overlay)
        if args.num is None or args.num < 1:
            raise ConfigError(f"--num: must be >= 1, got {args.num}")
        if args.chunk is not None and args.chunk < 1:
            raise ConfigError(f"--chunk: must be >= 1, got {args.chunk}")
        if args.seed is not None and args.seed < 0:
            raise ConfigError(f"--seed: must be >= 0, got {args.seed}")
        method = args.method or config.solver["method"]
        if method not in ("admm", "admm-parallel"):
            raise ConfigError(
                f"{config.source}: solver.method: batches solve with "
                f"admm or admm-parallel, got {method!r}"
            )
        batch.check_group(args.processes, args.process_id, args.coordinator, args.num)
        if not args.coordinator_timeout > 0:
            raise ConfigError(f"--coordinator-timeout: must be > 0, got {args.coordinator_timeout}")
        launcher = args.processes > 1 and args.process_id is None
        if args.process_id is not None:  # before any other JAX call
            batch.join(args.coordinator, args.processes, args.process_id, args.coordinator_timeout)
        devices = None if launcher else batch.resolve_devices(args.devices)
        # every sampled problem must be a valid config before anything is compiled
        batch.problem_configs(config, batch.sample_formations(config, args.num, args.seed))
        out = pathlib.Path(args.out) if args.out else pathlib.Path("runs") / f"{config.name}_batch"
        batch.check_writable(out, args.force)
    except (ConfigError, io.OutputExistsError) as e:
        return _error(str(e))
    if launcher:  # everything checked: the same command as K processes of one group
        return batch.launch(args.argv, args.processes)
    cache = enable_compilation_cache()
    chunk = args.chunk or config.batch["chunk_size"]
    print(
        f"jaxadmm batch: {config.name} ({config.problem['num_agents']} "
        f"{config.problem['agent']}s, N = {config.problem['knots']}), {args.num} problems, "
        f"method {method}, {batch.chunk_shape(args.num, chunk, len(devices))} lanes "
        f"(scheduler {batch.pick_scheduler(config.batch['scheduler'], devices)}) on "
        f"{len(devices)} device(s)",
        flush=True,
    )
    print(f"  compiling (persistent cache: {cache or 'off'}) and solving ...", flush=True)
    result = batch.solve_batch(
        config,
        args.num,
        seed=args.seed,
        chunk_size=chunk,
        devices=devices,
        progress=not args.quiet,
        method=method,
    )
    if jax.process_index() == 0:
        try:
            batch.save_batch(result, out, force=args.force)
        except (OSError, io.OutputExistsError) as e:
            return _error(f"{out}: cannot write results: {e}")
    print(
        f"  converged {result.num_converged}/{result.num_problems} "
        f"({100 * result.success_rate:.1f} %); compile {result.compile_time_s:.2f} s, solve "
        f"{result.solve_time_s:.2f} s ({result.problems_per_second:.2f} problems/s, lanes "
        f"busy {100 * result.lane_utilisation:.0f} %; solved again from the other start: "
        f"{result.num_retried} problems)"
        f"\n  wrote {out}/ (batch.npz, batch_summary.json, batch_success.png, "
        "batch_distributions.png)",
        flush=True,
    )
    return 0 if result.num_converged == result.num_problems else 1


def cmd_mpc(args) -> int:
    """Exit 0 when the load reached its goal, 1 otherwise (still written), 2 on bad input."""
    from jaxadmm.app import mpc_results
    from jaxadmm.app import results as io
    from jaxadmm.app.cache import enable_compilation_cache
    from jaxadmm.app.config import ConfigError, load_config
    from jaxadmm.app.mpc import check, run, run_scenarios
    from jaxadmm.core.status import describe

    try:
        overrides = list(args.set)
        if args.steps is not None:
            overrides.append(f"mpc.steps={args.steps}")
        config = load_config(args.config, overrides, args.overlay)
        check(config)
        if args.scenarios < 1:
            raise ConfigError(f"--scenarios: must be at least 1, got {args.scenarios}")
        out = pathlib.Path(args.out) if args.out else pathlib.Path("runs") / f"{config.name}_mpc"
        mpc_results.check_writable(out, args.force)
    except (ConfigError, io.OutputExistsError) as e:
        return _error(str(e))
    cache = enable_compilation_cache()
    m = config.mpc
    print(
        f"jaxadmm mpc: {config.name} ({config.problem['num_agents']} "
        f"{config.problem['agent']}s), {m['horizon']} horizon, plant {m['plant']} "
        f"({m['plant_integrator']} x {m['substeps']}), replan {m['replan']} "
        f"({m['outer_iterations']} outer iterations)",
        flush=True,
    )
    print(f"  compiling (persistent cache: {cache or 'off'}) and flying ...", flush=True)

    def progress(j, r):
        if not args.quiet:
            print(
                f"  step {j:4d}  knot {r['knot']:4d}  {describe(r['status']):<14} "
                f"outer {r['outer']:4d}  solve {r['solve_time'] * 1e3:8.1f} ms",
                flush=True,
            )

    if args.scenarios > 1:
        runs = run_scenarios(config, args.scenarios, progress=progress)
        closed = runs[0]
    else:
        runs = closed = run(config, progress=progress)
    try:
        mpc_results.save(runs, out, force=args.force)
    except (OSError, io.OutputExistsError) as e:
        return _error(f"{out}: cannot write results: {e}")
    sm = closed.summary()
    rate = sm["replan_rate_hz"]
    print(
        f"  stop: {closed.stop}; goal error {sm['goal_error_m']:.3g} m (open loop "
        f"{sm['open_loop_goal_error_m']:.3g} m); replans {sm['replans']}: "
        + ", ".join(f"{k} {v}" for k, v in sm["statuses"].items())
        + f"\n  first solve {sm['replan_solve_time_s']['first']:.2f} s; warm replans median "
        + (
            f"{sm['replan_solve_time_s']['median_warm'] * 1e3:.1f} ms ({rate:.1f} Hz), "
            f"{sm['replan_outer_iterations']['median_warm']:.0f} outer iterations"
            if rate
            else "-"
        )
        + f"; compile {sm['compile_time_s']:.2f} s"
        + f"\n  wrote {out}/ (closed_loop.npz, mpc_summary.json, closed_loop.png"
        + (", scenarios.npz)" if args.scenarios > 1 else ")"),
        flush=True,
    )
    if args.scenarios > 1:
        many = mpc_results.scenarios_summary(runs)
        print(
            f"  scenarios: {many['reached_goal']}/{many['count']} reached the goal; goal error "
            f"median {many['goal_error_m']['median']:.3g} m, max {many['goal_error_m']['max']:.3g}"
            f" m (open loop median {many['open_loop_goal_error_m']['median']:.3g} m)",
            flush=True,
        )
        return 0 if many["reached_goal"] == many["count"] else 1
    return 0 if closed.stop == "goal" else 1


def cmd_view(args) -> int:
    from jaxadmm.viewer import view_command

    return view_command(args.run_dir, host=args.host, port=args.port, export=args.export)


def main(argv=None) -> int:
    """Run the command line; returns the exit code (argparse errors too, as 2)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(argv)
        args.argv = argv
    except SystemExit as e:  # --help (0) or a usage error (2, one line already printed)
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    try:
        if args.command == "solve":
            return cmd_solve(args)
        if args.command == "batch":
            return cmd_batch(args)
        if args.command == "mpc":
            return cmd_mpc(args)
        return cmd_view(args)
    except KeyboardInterrupt:
        return _error("interrupted")


if __name__ == "__main__":
    sys.exit(main())
