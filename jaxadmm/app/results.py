"""Result files: `result.npz`, `summary.json` and figures, written atomically; the one
definition of their format (file names, arrays, summary keys), which the viewer reads through.

Format (other tools read it): see README "Result files". Every file is first written to a
temporary name in the same directory (`.NAME.XXXX.tmp`, hidden) and then renamed over the final
name (`os.replace`), so an interrupted run leaves either the previous file or the new one, never
a broken one. summary.json is written last and marks a complete run: overwriting a run (force)
first removes the old summary.json, so an interrupted overwrite never pairs an old summary with
a new result.npz. summary.json is strict JSON: a non-finite number (a failed solve's cost, say)
is written as null.

The module needs only NumPy at import time (the viewer and tools read files without JAX).
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import tempfile
import zipfile

import numpy as np
from numpy.lib.npyio import NpzFile

# --- the format ----------------------------------------------------------------------------

RESULT_NPZ = "result.npz"
SUMMARY_JSON = "summary.json"
RESULT_FILES = (RESULT_NPZ, SUMMARY_JSON)
# a closed loop's files (`jaxadmm mpc`, written by `mpc_results`)
CLOSED_LOOP_NPZ = "closed_loop.npz"
SCENARIOS_NPZ = "scenarios.npz"
MPC_SUMMARY_JSON = "mpc_summary.json"
BATCH_NPZ = "batch.npz"
BATCH_SUMMARY_JSON = "batch_summary.json"
BATCH_FILES = (BATCH_NPZ, BATCH_SUMMARY_JSON)
BATCH_FIGURES = ("batch_success.png", "batch_distributions.png")

# result.npz: the arrays every run has, with their number of dimensions
ARRAY_NDIMS = {
    "t": 1,
    "load_states": 2,
    "load_controls": 2,
    "agent_states": 3,
    "agent_controls": 3,
    "violation_history": 1,
    "cost_history": 1,
}
REQUIRED_ARRAYS = tuple(ARRAY_NDIMS)
TRAJECTORY_ARRAYS = ("load_states", "load_controls", "agent_states", "agent_controls")
# arrays a run may have (tensions: each cable's pull along itself, (b, N-1); the viewer
# colours the cables by it)
OPTIONAL_ARRAYS = ("iterate_load_states", "iterate_agent_states", "tensions")
# the optional per-outer-iteration histories, stored as f"{key}_history"
HISTORY_KEYS = (
    "penalty",
    "primal_residual",
    "dual_residual",
    "cable_length_error",
    "agent_motion",
)

# summary.json: required top-level fields, fields of its "model" object, and obstacles
REQUIRED_SUMMARY_KEYS = ("status", "model")
REQUIRED_MODEL_KEYS = ("dim", "agent", "num_agents")
AGENT_KINDS = ("quadrotor", "double_integrator")
# agent_states rows: a quadrotor's [r (3), q (4, w x y z), v (3), ω (3)], a double
# integrator's [p (d), v (d)] (the layouts of jaxadmm.models, which tests check them against)
QUADROTOR_STATE_WIDTH = 13
QUATERNION = slice(3, 7)


def agent_state_width(agent: str, dim: int) -> int:
    """nx of agent_states for an agent kind and dimension."""
    return QUADROTOR_STATE_WIDTH if agent == "quadrotor" else 2 * dim


OBSTACLE_FIELDS = {
    "vertical_cylinder": ("x", "y", "radius"),
    "horizontal_cylinder": ("x", "z", "radius"),
}


class OutputExistsError(FileExistsError):
    """The run directory already holds results and --force was not given."""


class ResultFileError(ValueError):
    """A result file that is missing, truncated or not in the jaxadmm format."""


def _stage(path: pathlib.Path, write) -> pathlib.Path:
    """Call write(file_object) on a new temporary file next to path (hidden, `.NAME.XXXX.tmp`),
    fsync it and return its path; on any failure (KeyboardInterrupt included) remove it."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise
    return pathlib.Path(tmp)


def _commit(tmp: pathlib.Path, path: pathlib.Path) -> None:
    try:
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: pathlib.Path, write) -> None:
    """Call write(file_object) on a temporary file next to path, fsync it, rename it to path.

    An interruption at any point leaves path as it was (or absent) and no temporary file
    behind, except after a hard kill (SIGKILL, power loss), which can leave only the hidden
    `.NAME.XXXX.tmp` file, never a partial `NAME`.
    """
    path = pathlib.Path(path)
    _commit(_stage(path, write), path)
    _fsync_dir(path.parent)


def _fsync_dir(directory) -> None:
    """Make a rename durable (best effort: not every platform can open a directory)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _json_safe(obj):
    """obj with NumPy scalars/arrays as Python values and non-finite floats as None."""
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _json_bytes(obj) -> bytes:
    return (json.dumps(_json_safe(obj), indent=2, allow_nan=False) + "\n").encode()


def write_json(path, obj) -> None:
    data = _json_bytes(obj)
    atomic_write_bytes(path, lambda f: f.write(data))


def write_npz(path, arrays: dict) -> None:
    atomic_write_bytes(path, lambda f: np.savez(f, **arrays))


def write_bytes(path, data: bytes) -> None:
    """Write data to path atomically (`atomic_write_bytes`): the writer `plots` is given."""
    atomic_write_bytes(path, lambda f: f.write(data))


# --- what a solution's files hold ------------------------------------------------------------


def result_arrays(solution) -> dict:
    """The arrays of result.npz from a `Solution`."""
    h = solution.history
    arrays = {
        "t": solution.t,
        "load_states": solution.load_states,
        "load_controls": solution.load_controls,
        "agent_states": solution.agent_states,
        "agent_controls": solution.agent_controls,
        "violation_history": h["max_violation"],
        "cost_history": h["cost"],
    }
    for key in HISTORY_KEYS:
        if key in h:
            arrays[f"{key}_history"] = h[key]
    if solution.iterates is not None:
        arrays["iterate_load_states"], arrays["iterate_agent_states"] = solution.iterates
    config = getattr(solution, "config", None)
    if config is not None:  # each cable's pull along itself, (b, N-1) (the viewer colours by it)
        from jaxadmm.app import verify

        arrays["tensions"] = verify.cable_tensions(arrays, model_summary(config))
    return arrays


def summary(solution) -> dict:
    """The summary.json object of a `Solution`, built from its fields and its config.

    An object without a config (a stand-in for a Solution) gives its own `summary()`.
    """
    config = getattr(solution, "config", None)
    if config is None:
        return solution.summary()
    from jaxadmm.app import verify  # the models (JAX): imported only when a summary is built

    d = solution.load_states.shape[1] // 2
    model = model_summary(config)
    arrays = {k: getattr(solution, k) for k in TRAJECTORY_ARRAYS}
    admm_method = solution.method in ("admm", "admm-parallel")
    return {
        "status": solution.status,
        "converged": solution.converged,
        "stop_tests": solution.stop_tests,
        "presolve": solution.presolve,
        "inner_stops": getattr(solution, "inner_stops", {}),
        "optimality": getattr(solution, "optimality", None),
        "method": solution.method,
        "coordination": config.coordination(solution.method),
        "coordination_fallback": getattr(solution, "coordination_fallback", None),
        # ADMM's resolved iLQR caps [every outer iteration, the first], Newton-row, first-knot,
        # distance-row and goal-row ratios; None for the joint and rounds methods (settings of
        # their own)
        "inner_caps": list(config.inner_caps(solution.method)) if admm_method else None,
        "newton_penalty_ratio": config.newton_ratio() if admm_method else None,
        "first_knot_penalty_ratio": config.first_knot_ratio() if admm_method else None,
        "distance_penalty_ratio": config.distance_ratio() if admm_method else None,
        "goal_penalty_ratio": config.goal_ratio() if admm_method else None,
        # the quadrotors' start after ADMM's presolve (point masses start carried either way);
        # None without a presolve and for the joint and rounds methods
        "agent_start": kept_start(solution) if admm_method and config.solver["presolve"] else None,
        # ADMM's second solve from the other quadrotor start after a first that did not
        # converge (`solve.with_retry`): None where there was none
        "retry": getattr(solution, "retry", None),
        "outer_iterations": solution.outer_iterations,
        "solve_time_s": solution.solve_time_s,
        "compile_time_s": solution.compile_time_s,
        "cost": solution.cost,
        "max_violation": solution.max_violation,
        "max_cable_length_error_m": solution.max_cable_length_error_m,
        "load_start": solution.load_states[0, :d].tolist(),
        "load_goal": config.load_goal(start=solution.load_states[0, :d]).tolist(),
        "model": model,
        "cables": verify.check_cables(arrays, model),
        "config": config.name,
        "overlays": list(config.overlays),
        "obstacles": obstacle_summary(config),
        "limits": {k: v for k, v in config.limits.items() if v is not None and v is not False},
    }


def kept_start(solution) -> str:
    """The quadrotor start of the plan returned: the retry's where ADMM kept its second solve
    (`solve.with_retry`), else the config's (`Config.agent_start`)."""
    retry = getattr(solution, "retry", None)
    if retry and retry["kept"] == "retry":
        return retry["agent_start"]
    return solution.config.agent_start()


def model_summary(config) -> dict:
    """The `model` block of summary.json."""
    from jaxadmm.app import build  # JAX: imported only when a summary is built

    p, ag = config.problem, config.agent
    b = p["num_agents"]
    lengths = build.cable_lengths(config).tolist()
    compat = p["report_compat"]
    mask = build.load_cable_mask(config).tolist()
    return {
        "dim": p["dim"],
        "agent": p["agent"],
        "num_agents": b,
        "cable_model": p["cable_model"],
        "cable_direction": p["cable_direction"],
        "integrator": p["integrator"],
        "dt": config.dt,
        "N": p["knots"],
        "agent_mass": ag["mass"],
        "load_mass": config.load["mass"],
        "cable_length": lengths,
        "inertia": list(ag["inertia"]),
        "arm_length": ag["arm_length"],
        "km": ag["km"],
        "report_compat": compat,
        "load_gravity": build.load_has_gravity(config),
        "load_cable_mask": mask,
        "quat_mode": "rotation",
    }


def obstacle_summary(config) -> list:
    """The `obstacles` list of summary.json (the viewer draws them): cylinders with their own
    radius and the clearance each kind of body keeps."""
    ob = config.obstacles
    extra = {
        "agent_clearance": config.clearance("agent"),
        "load_clearance": config.clearance("load"),
    }
    out = [
        dict(kind="vertical_cylinder", x=x, y=y, radius=r, **extra)
        for x, y, r in ob["vertical"] or []
    ]
    out += [
        dict(kind="horizontal_cylinder", x=x, z=z, radius=r, **extra)
        for x, z, r in ob["horizontal"] or []
    ]
    return out


# --- writing ---------------------------------------------------------------------------------


def check_writable(directory, force: bool = False) -> pathlib.Path:
    """Refuse, before anything is computed or written, a directory that already holds results
    (unless force) or that cannot be created or written. Creates nothing.

    Raises OutputExistsError (a FileExistsError) with a one-line message.
    """
    directory = pathlib.Path(directory)
    if directory.exists() and not directory.is_dir():
        raise OutputExistsError(f"{directory}: exists and is not a directory")
    existing = [n for n in RESULT_FILES if (directory / n).exists()]
    if existing and not force:
        raise OutputExistsError(
            f"{directory}: already holds {', '.join(existing)} (use --force to overwrite)"
        )
    # the nearest existing ancestor must be a directory we may create entries in
    probe = directory.absolute()
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise OutputExistsError(f"{directory}: cannot be created ({probe} is not a directory)")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise OutputExistsError(f"{directory}: cannot be written ({probe} is not writable)")
    return directory


def save(solution, directory, force: bool = False, figures: bool = True) -> pathlib.Path:
    """Write result.npz, summary.json (and figures) of a solution into directory.

    Refuses (OutputExistsError) a directory holding results unless force. result.npz and
    summary.json are both staged as temporary files first (the slow part: serialising and the
    figures), then renamed into place one after the other, the old summary.json removed just
    before: an interruption leaves the previous run intact, or (only inside the two renames) a
    run without summary.json, which `load_result` reports as incomplete, never an old summary
    beside a new result.npz.
    """
    directory = check_writable(directory, force)
    directory.mkdir(parents=True, exist_ok=True)
    npz, js = directory / RESULT_NPZ, directory / SUMMARY_JSON
    arrays, content = result_arrays(solution), summary(solution)
    staged = []
    try:
        staged.append(_stage(npz, lambda f: np.savez(f, **arrays)))
        staged.append(_stage(js, lambda f: f.write(_json_bytes(content))))
        if figures:
            from jaxadmm.app import plots  # matplotlib: only when figures are asked for

            plots.save_figures([solution], directory, write_bytes)
        js.unlink(missing_ok=True)
        _commit(staged[0], npz)
        _commit(staged[1], js)  # last: marks a complete run
    finally:
        for tmp in staged:
            tmp.unlink(missing_ok=True)
    _fsync_dir(directory)
    return directory


# --- reading ---------------------------------------------------------------------------------


class SingleArrayError(ValueError):
    """An .npy array (one array, not an .npz archive) saved under an archive's name."""


def read_npz(path) -> dict:
    """Every array of the .npz archive at path, never unpickling anything
    (np.load(..., allow_pickle=False)).

    Raises SingleArrayError for a single .npy array, and what np.load raises for anything else
    it cannot read (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError): the callers
    word the message.
    """
    z = np.load(path, allow_pickle=False)
    if not isinstance(z, NpzFile):  # an .npy array saved under the name
        raise SingleArrayError(f"{path}: a single array, not an .npz archive")
    with z:
        return {k: z[k] for k in z.files}


def read_json(path):
    """The JSON value in the file at path (UTF-8). Raises OSError, UnicodeDecodeError or
    json.JSONDecodeError."""
    return json.loads(pathlib.Path(path).read_bytes().decode("utf-8"))


def load_result(directory) -> tuple[dict, dict]:
    """Read back (arrays, summary) of a run directory, checking the schema.

    Raises ResultFileError (a ValueError, one line) for a missing, truncated, unreadable or
    foreign file. Never unpickles anything (np.load(..., allow_pickle=False)).
    """
    directory = pathlib.Path(directory)
    if not directory.is_dir():
        raise ResultFileError(f"{directory}: not a run directory (missing)")
    npz, js = directory / RESULT_NPZ, directory / SUMMARY_JSON
    for f in (npz, js):
        if not f.is_file():
            raise ResultFileError(f"{f}: missing (an incomplete or foreign run directory?)")
    try:
        with open(npz, "rb") as f:
            magic = f.read(6)
    except OSError as e:
        raise ResultFileError(f"{npz}: cannot read ({type(e).__name__})") from None
    if magic.startswith(b"\x93NUMPY"):
        raise ResultFileError(f"{npz}: not a result file (a single array, not an .npz)")
    if not magic.startswith(b"PK"):
        what = "empty" if not magic else "not a zip archive"
        raise ResultFileError(f"{npz}: not a readable result file ({what})")
    try:
        arrays = read_npz(npz)
    except SingleArrayError:
        raise ResultFileError(f"{npz}: not a result file (a single array, not an .npz)") from None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
        reason = " ".join(str(e).split()) or type(e).__name__
        raise ResultFileError(
            f"{npz}: not a readable result file ({type(e).__name__}: {reason[:200]})"
        ) from None
    try:
        content = read_json(js)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ResultFileError(f"{js}: not valid JSON ({' '.join(str(e).split())})") from None
    except OSError as e:
        raise ResultFileError(f"{js}: cannot read ({type(e).__name__})") from None
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise ResultFileError(f"{npz}: missing arrays {', '.join(missing)}")
    for k in REQUIRED_ARRAYS:
        if not np.issubdtype(arrays[k].dtype, np.number):
            raise ResultFileError(f"{npz}: array {k} is not numeric ({arrays[k].dtype})")
    if not isinstance(content, dict) or any(k not in content for k in REQUIRED_SUMMARY_KEYS):
        raise ResultFileError(f"{js}: not a jaxadmm summary (no status/model)")
    for k, nd in ARRAY_NDIMS.items():
        if arrays[k].ndim != nd:
            raise ResultFileError(
                f"{npz}: array {k} has {arrays[k].ndim} dimensions, expected {nd}"
            )
    N = arrays["t"].shape[0]
    if (
        arrays["load_states"].shape[0] != N
        or arrays["agent_states"].shape[1] != N
        or arrays["load_controls"].shape[0] != N - 1
        or arrays["agent_controls"].shape[1] != N - 1
        or arrays["agent_controls"].shape[0] != arrays["agent_states"].shape[0]
    ):
        raise ResultFileError(f"{npz}: state/control arrays disagree with t ({N} knots)")
    return arrays, content
