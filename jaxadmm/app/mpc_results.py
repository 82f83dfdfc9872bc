"""The files of a closed-loop run (`jaxadmm mpc`): closed_loop.npz (every array of
`mpc.ClosedLoop`; of scenario 0 with several), scenarios.npz (with several scenarios: the
same arrays with a leading scenario axis), mpc_summary.json and the figure closed_loop.png,
written atomically as
`results.save` writes a solve's (staged, then renamed; the summary last). The flown cables
are reported by their lengths and tensions (the rigid plant's tensions are never negative: a
rigid cable only pulls).
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from jaxadmm.app import results, verify
from jaxadmm.app.build import cable_lengths as build_lengths
from jaxadmm.core.status import Status

CLOSED_LOOP_NPZ = results.CLOSED_LOOP_NPZ
SCENARIOS_NPZ = results.SCENARIOS_NPZ
MPC_SUMMARY_JSON = results.MPC_SUMMARY_JSON
MPC_FILES = (CLOSED_LOOP_NPZ, SCENARIOS_NPZ, MPC_SUMMARY_JSON)


def arrays(closed) -> dict:
    """closed_loop.npz's arrays: every array field of the ClosedLoop."""
    return {
        f.name: np.asarray(getattr(closed, f.name))
        for f in dataclasses.fields(closed)
        if isinstance(getattr(closed, f.name), np.ndarray)
    }


def _median(a) -> float | None:
    return float(np.median(a)) if len(a) else None


def summary(closed) -> dict:
    """mpc_summary.json: the outcome (stop, goal errors closed and open loop), the replans
    (statuses, outer iterations, solve times after compilation, the replan rate), the
    disturbances and options of the run (the mpc section), the flown cables, and the fields a
    run's summary.json has that the viewer reads (status, model, obstacles, totals)."""
    c = closed.config
    d = closed.load_states.shape[1] // 2
    statuses = {}
    for code in closed.status:
        label = Status(int(code)).label
        statuses[label] = statuses.get(label, 0) + 1
    warm = closed.solve_time[1:]
    L = closed.agent_states[:, :, :d] - closed.load_states[None, :, :d]
    lengths = np.linalg.norm(L, axis=-1)
    nominal = np.asarray(build_lengths(c))[:, None]
    median_warm = _median(warm)
    reached = closed.stop == "goal"
    return {
        "status": "goal reached" if reached else f"goal not reached ({closed.stop})",
        "converged": bool(reached),
        "method": "mpc: warm-started ADMM replans",
        "config": c.name,
        "overlays": list(c.overlays),
        "stop": closed.stop,
        "replans": int(len(closed.status)),
        "knots_flown": int(closed.load_controls.shape[0]),
        "time_flown_s": float(closed.times[-1]),
        "load_start": closed.load_states[0, :d].tolist(),
        "load_goal": closed.goal().tolist(),
        "goal_error_m": closed.goal_error(),
        "open_loop_goal_error_m": closed.goal_error(open_loop=True),
        "statuses": statuses,
        "converged_replans": int(np.sum(closed.status == Status.CONVERGED)),
        "fallbacks": int(np.sum(closed.fallback)),
        "outer_iterations": int(np.sum(closed.outer_iterations)),
        "replan_outer_iterations": {
            "first": int(closed.outer_iterations[0]),
            "median_warm": _median(closed.outer_iterations[1:]),
        },
        "solve_time_s": float(np.sum(closed.solve_time)),
        "replan_solve_time_s": {
            "first": float(closed.solve_time[0]),
            "median_warm": median_warm,
            "max_warm": float(np.max(warm)) if len(warm) else None,
        },
        "replan_rate_hz": None if not median_warm else 1.0 / median_warm,
        "compile_time_s": float(np.sum(closed.compile_time)),
        "cost": float(closed.cost[0]),
        "max_violation": float(np.max(closed.max_violation)),
        "max_prediction_error_m": float(np.max(closed.prediction_error)),
        "max_tracking_error_m": float(np.max(closed.tracking_error)),
        "flown_cable_length_m": [float(np.min(lengths)), float(np.max(lengths))],
        "max_cable_length_error_m": float(np.max(np.abs(lengths - nominal))),
        "min_tension_n": float(np.min(closed.tensions)),
        # the configured limits on the flown states (verify.check_limits; its tension item
        # reads the flown controls, i.e. the plans' cable inputs)
        "flown_limits": verify.check_limits(closed),
        "mpc": dict(c.mpc),
        "model": results.model_summary(c),
        "obstacles": results.obstacle_summary(c),
    }


def check_writable(directory, force: bool = False) -> pathlib.Path:
    """`results.check_writable` for the closed-loop files."""
    directory = pathlib.Path(directory)
    existing = [n for n in MPC_FILES if (directory / n).exists()]
    if existing and not force:
        raise results.OutputExistsError(
            f"{directory}: already holds {', '.join(existing)} (use --force to overwrite)"
        )
    return results.check_writable(directory, force=True)


def scenarios_summary(runs) -> dict:
    """The "scenarios" block of mpc_summary.json for several closed loops: how many reached
    the goal, the goal errors closed and open loop (median, max) and each one's outcome."""
    closed = np.array([r.goal_error() for r in runs])
    open_ = np.array([r.goal_error(open_loop=True) for r in runs])
    return {
        "count": len(runs),
        "reached_goal": int(sum(r.stop == "goal" for r in runs)),
        "goal_error_m": {"median": float(np.median(closed)), "max": float(np.max(closed))},
        "open_loop_goal_error_m": {"median": float(np.median(open_)), "max": float(np.max(open_))},
        "per_scenario": [
            {
                "stop": r.stop,
                "goal_error_m": float(c),
                "open_loop_goal_error_m": float(o),
                "converged_replans": int(np.sum(r.status == Status.CONVERGED)),
                "fallbacks": int(np.sum(r.fallback)),
            }
            for r, c, o in zip(runs, closed, open_)
        ],
    }


def save(closed, directory, force: bool = False, figures: bool = True) -> pathlib.Path:
    """Write closed_loop.npz, mpc_summary.json (and closed_loop.png) into directory, staged
    and renamed (the summary last, marking a complete run). closed: a ClosedLoop, or a list of
    them (scenarios: scenario 0 in closed_loop.npz and the figure, all in scenarios.npz, the
    "scenarios" block in the summary). Refuses a directory holding a closed loop unless
    force (OutputExistsError)."""
    runs = list(closed) if isinstance(closed, (list, tuple)) else [closed]
    directory = check_writable(directory, force)
    directory.mkdir(parents=True, exist_ok=True)
    npz, js = directory / CLOSED_LOOP_NPZ, directory / MPC_SUMMARY_JSON
    many = directory / SCENARIOS_NPZ
    data, content = arrays(runs[0]), summary(runs[0])
    stacked = None
    if len(runs) > 1:
        content["scenarios"] = scenarios_summary(runs)
        stacked = {k: np.stack([arrays(r)[k] for r in runs]) for k in data}
    staged = []
    try:
        staged.append((results._stage(npz, lambda f: np.savez(f, **data)), npz))
        if stacked is not None:
            staged.append((results._stage(many, lambda f: np.savez(f, **stacked)), many))
        staged.append((results._stage(js, lambda f: f.write(results._json_bytes(content))), js))
        if figures:
            from jaxadmm.app import plots

            plots.closed_loop_figure(runs[0], directory / "closed_loop.png", results.write_bytes)
        js.unlink(missing_ok=True)
        if stacked is None:
            many.unlink(missing_ok=True)
        for tmp, path in staged:  # the summary last
            results._commit(tmp, path)
    finally:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
    results._fsync_dir(directory)
    return directory


def load(directory) -> tuple[dict, dict]:
    """(arrays, summary) of a closed-loop run's directory (ResultFileError when incomplete)."""
    directory = pathlib.Path(directory)
    js = directory / MPC_SUMMARY_JSON
    if not js.exists():
        raise results.ResultFileError(f"{directory}: no {MPC_SUMMARY_JSON} (not a complete run)")
    return results.read_npz(directory / CLOSED_LOOP_NPZ), results.read_json(js)
