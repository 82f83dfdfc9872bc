"""Reading and validating run directories (``result.npz`` + ``summary.json``), batches and
closed loops (``closed_loop.npz`` + ``mpc_summary.json``: the flown trajectories, each
replan's plan shown as an "iterate").

The format (file names, arrays, summary fields) and the safe readers are those of
`jaxadmm.app.results`; this module adds the checks the viewer needs before drawing, each
failure a `ViewerInputError` naming the file.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

import jaxadmm.app.results as fmt
from jaxadmm.app.results import (
    AGENT_KINDS,
    OBSTACLE_FIELDS,
    OPTIONAL_ARRAYS,
    REQUIRED_ARRAYS,
    REQUIRED_MODEL_KEYS,
)

__all__ = [
    "AGENT_KINDS",
    "OBSTACLE_FIELDS",
    "OPTIONAL_ARRAYS",
    "REQUIRED_ARRAYS",
    "REQUIRED_MODEL_KEYS",
    "RunData",
    "ViewerInputError",
    "is_batch_dir",
    "is_closed_loop_dir",
    "load_closed_loop",
    "load_batch",
    "load_run",
    "load_runs",
]


class ViewerInputError(ValueError):
    """A run or batch directory that the viewer cannot read; the message names the file."""


@dataclasses.dataclass(frozen=True)
class RunData:
    """One solved problem.

    Arrays: ``t (N,)``, ``load_states (N, 2d)``, ``load_controls (N-1, m)``,
    ``agent_states (b, N, nx)``, ``agent_controls (b, N-1, nu)``, ``violation_history (K,)``,
    ``cost_history (K,)``; optional ``iterate_load_states (K', N, 2d)``,
    ``iterate_agent_states (K', b, N, nx)``, ``tensions (b, N-1)``.
    """

    source: str
    summary: dict[str, Any]
    t: np.ndarray
    load_states: np.ndarray
    load_controls: np.ndarray
    agent_states: np.ndarray
    agent_controls: np.ndarray
    violation_history: np.ndarray
    cost_history: np.ndarray
    iterate_load_states: np.ndarray | None = None
    iterate_agent_states: np.ndarray | None = None
    tensions: np.ndarray | None = None

    @property
    def model(self) -> dict[str, Any]:
        return self.summary["model"]

    @property
    def dim(self) -> int:
        return self.load_states.shape[1] // 2

    @property
    def num_agents(self) -> int:
        return self.agent_states.shape[0]

    @property
    def num_knots(self) -> int:
        return self.t.shape[0]

    @property
    def is_quadrotor(self) -> bool:
        return self.model["agent"] == "quadrotor"

    @property
    def num_iterates(self) -> int:
        """Number of stored outer-iteration iterates (0 when none were stored)."""
        return 0 if self.iterate_load_states is None else self.iterate_load_states.shape[0]

    @property
    def obstacles(self) -> list[dict[str, Any]]:
        return list(self.summary.get("obstacles") or [])


def _fail(file: Path | str, what: str) -> NoReturn:
    raise ViewerInputError(f"{file}: {what}")


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        _fail(path, "file not found")
    try:
        return {key: np.asarray(a) for key, a in fmt.read_npz(path).items()}
    except fmt.SingleArrayError:
        _fail(path, "not an .npz archive (a single .npy array)")
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        _fail(path, f"not a readable .npz archive (truncated or foreign file): {exc}")


def _read_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        _fail(path, "file not found")
    try:
        data = fmt.read_json(path)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        _fail(path, f"not valid JSON: {exc}")
    if not isinstance(data, dict):
        _fail(path, f"expected a JSON object, got {type(data).__name__}")
    return data


def _check_summary(summary: Any, where: str) -> None:
    if not isinstance(summary, dict):
        _fail(where, f"expected an object, got {type(summary).__name__}")
    if "status" not in summary:
        _fail(where, "missing field 'status'")
    model = summary.get("model")
    if not isinstance(model, dict):
        _fail(where, "missing object field 'model'")
    missing = [k for k in REQUIRED_MODEL_KEYS if k not in model]
    if missing:
        _fail(where, f"'model' lacks field(s) {', '.join(missing)}")
    if model["agent"] not in AGENT_KINDS:
        _fail(where, f"model.agent is {model['agent']!r}, expected one of {AGENT_KINDS}")
    if model["dim"] not in (2, 3):
        _fail(where, f"model.dim is {model['dim']!r}, expected 2 or 3")
    obstacles = summary.get("obstacles") or []
    if not isinstance(obstacles, list):
        _fail(where, "'obstacles' must be a list")
    for i, obs in enumerate(obstacles):
        fields = OBSTACLE_FIELDS.get(obs.get("kind")) if isinstance(obs, dict) else None
        if fields is None:
            _fail(
                where, f"obstacles[{i}] has unknown kind (expected one of {tuple(OBSTACLE_FIELDS)})"
            )
        if any(not isinstance(obs.get(f), (int, float)) for f in fields):
            _fail(where, f"obstacles[{i}] ({obs['kind']}) needs numeric fields {fields}")


def _check_arrays(arrays: dict[str, np.ndarray], summary: dict[str, Any], where: str) -> None:
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    if missing:
        _fail(
            where,
            f"missing required array(s) {', '.join(missing)} (found: {', '.join(sorted(arrays)) or 'none'})",
        )
    for key, arr in arrays.items():
        if key in REQUIRED_ARRAYS + OPTIONAL_ARRAYS and not np.issubdtype(arr.dtype, np.number):
            _fail(where, f"array {key} has non-numeric dtype {arr.dtype}")

    def shape_error(key: str, expected: str) -> None:
        _fail(where, f"array {key} has shape {arrays[key].shape}, expected {expected}")

    model = summary["model"]
    d, b = int(model["dim"]), int(model["num_agents"])
    t = arrays["t"]
    if t.ndim != 1 or t.shape[0] < 2:
        shape_error("t", "(N,) with N >= 2")
    n = t.shape[0]
    nx = fmt.agent_state_width(model["agent"], d)
    expected = {
        "load_states": ((n, 2 * d), f"(N, 2d) = ({n}, {2 * d})"),
        "agent_states": ((b, n, nx), f"(b, N, nx) = ({b}, {n}, {nx}) for {model['agent']}"),
    }
    for key, (shape, text) in expected.items():
        if arrays[key].shape != shape:
            shape_error(key, text)
    if arrays["load_controls"].ndim != 2 or arrays["load_controls"].shape[0] != n - 1:
        shape_error("load_controls", f"(N-1, m) with N-1 = {n - 1}")
    ac = arrays["agent_controls"]
    if ac.ndim != 3 or ac.shape[:2] != (b, n - 1):
        shape_error("agent_controls", f"(b, N-1, nu) with b = {b}, N-1 = {n - 1}")
    vh, ch = arrays["violation_history"], arrays["cost_history"]
    if vh.ndim != 1 or ch.shape != vh.shape:
        _fail(
            where,
            f"violation_history {vh.shape} and cost_history {ch.shape} must be equal (K,) vectors",
        )
    it_load, it_agents = arrays.get("iterate_load_states"), arrays.get("iterate_agent_states")
    if (it_load is None) != (it_agents is None):
        _fail(where, "iterate_load_states and iterate_agent_states must be stored together")
    if it_load is not None:
        k = it_load.shape[0] if it_load.ndim == 3 else -1
        if it_load.shape != (k, n, 2 * d) or k < 1:
            shape_error("iterate_load_states", f"(K, N, 2d) with N = {n}, 2d = {2 * d}")
        if it_agents.shape != (k, b, n, nx):
            shape_error("iterate_agent_states", f"(K, b, N, nx) = ({k}, {b}, {n}, {nx})")
    if "tensions" in arrays and arrays["tensions"].shape != (b, n - 1):
        shape_error("tensions", f"(b, N-1) = ({b}, {n - 1})")


def _make_run(arrays: dict[str, np.ndarray], summary: dict[str, Any], source: str) -> RunData:
    fields = {
        k: np.asarray(arrays[k], dtype=np.float64)
        for k in REQUIRED_ARRAYS + OPTIONAL_ARRAYS
        if k in arrays
    }
    return RunData(source=source, summary=summary, **fields)


def is_batch_dir(path: str | Path) -> bool:
    """True when ``path`` holds ``batch.npz`` (a batch of problems)."""
    return (Path(path) / fmt.BATCH_NPZ).is_file()


def load_run(run_dir: str | Path) -> RunData:
    """Read and check ``run_dir/result.npz`` and ``run_dir/summary.json``."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        _fail(run_dir, "not a directory")
    npz_path, json_path = run_dir / fmt.RESULT_NPZ, run_dir / fmt.SUMMARY_JSON
    arrays = _read_npz(npz_path)
    summary = _read_json(json_path)
    _check_summary(summary, str(json_path))
    _check_arrays(arrays, summary, str(npz_path))
    return _make_run(arrays, summary, str(run_dir))


def load_batch(batch_dir: str | Path) -> list[RunData]:
    """Read and check ``batch.npz`` (arrays with a leading problem axis M) and ``batch_summary.json``."""
    batch_dir = Path(batch_dir)
    npz_path, json_path = batch_dir / fmt.BATCH_NPZ, batch_dir / fmt.BATCH_SUMMARY_JSON
    arrays = _read_npz(npz_path)
    problems = _read_json(json_path).get("problems")
    if not isinstance(problems, list) or not problems:
        _fail(json_path, "missing non-empty list field 'problems'")
    m = len(problems)
    bad = [k for k, a in arrays.items() if a.ndim == 0 or a.shape[0] != m]
    if bad:
        _fail(
            npz_path,
            f"array(s) {', '.join(bad)} lack a leading problem axis of length {m} "
            "(from batch_summary.json)",
        )
    runs = []
    for i, summary in enumerate(problems):
        _check_summary(summary, f"{json_path} (problems[{i}])")
        sliced = {k: a[i] for k, a in arrays.items()}
        _check_arrays(sliced, summary, f"{npz_path} (problem {i})")
        runs.append(_make_run(sliced, summary, f"{batch_dir}#{i}"))
    return runs


def is_closed_loop_dir(path: str | Path) -> bool:
    """True when ``path`` holds ``closed_loop.npz`` (a `jaxadmm mpc` run)."""
    return (Path(path) / fmt.CLOSED_LOOP_NPZ).is_file()


def closed_loop_arrays(a: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A closed loop's arrays in a run's layout: the flown trajectories over its T+1 knots,
    the replans' max violation and cost as the histories, and replan j as iterate j: the
    flown states up to its knot t_j, its plan from there (its last state held past its end)."""
    XL, XA = a["load_states"], a["agent_states"]
    T1 = XL.shape[0]
    its_l, its_a = [], []
    for j, k0 in enumerate(a["step_knot"].astype(int)):
        pl, pa = a["plans_load"][j], a["plans_agents"][j]
        valid = int(np.sum(np.isfinite(pl[:, 0])))
        n = min(valid, T1 - k0)
        L, A = XL.copy(), XA.copy()
        L[k0 : k0 + n], A[:, k0 : k0 + n] = pl[:n], pa[:, :n]
        L[k0 + n :], A[:, k0 + n :] = pl[n - 1], pa[:, n - 1 : n]
        its_l.append(L)
        its_a.append(A)
    return {
        "t": a["times"],
        "load_states": XL,
        "load_controls": a["load_controls"],
        "agent_states": XA,
        "agent_controls": a["agent_controls"],
        "violation_history": a["max_violation"],
        "cost_history": a["cost"],
        "iterate_load_states": np.stack(its_l),
        "iterate_agent_states": np.stack(its_a),
        "tensions": a["tensions"].T,
    }


def load_closed_loop(run_dir: str | Path) -> RunData:
    """Read and check a `jaxadmm mpc` directory as a run (`closed_loop_arrays`)."""
    run_dir = Path(run_dir)
    npz_path, json_path = run_dir / fmt.CLOSED_LOOP_NPZ, run_dir / fmt.MPC_SUMMARY_JSON
    raw = _read_npz(npz_path)
    summary = _read_json(json_path)
    _check_summary(summary, str(json_path))
    needed = ("times", "load_states", "agent_states", "plans_load", "plans_agents", "step_knot")
    missing = [k for k in needed if k not in raw]
    if missing:
        _fail(npz_path, f"missing closed-loop array(s) {', '.join(missing)}")
    arrays = closed_loop_arrays(raw)
    _check_arrays(arrays, summary, str(npz_path))
    return _make_run(arrays, summary, str(run_dir))


def load_runs(path: str | Path) -> list[RunData]:
    """All problems of a run directory (one), a batch directory (M) or a closed loop (one)."""
    if is_batch_dir(path):
        return load_batch(path)
    if is_closed_loop_dir(path):
        return [load_closed_loop(path)]
    return [load_run(path)]
