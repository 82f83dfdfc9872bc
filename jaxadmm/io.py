"""Result files: `result.npz`, `summary.json` and figures, written atomically.

Format (other tools read it): see README "Result files". Every file is first written to a
temporary name in the same directory and then renamed over the final name (`os.replace`), so
an interrupted run leaves either the previous file or the new one, never a broken one.
"""

from __future__ import annotations

import json
import os
import pathlib
import tempfile

import numpy as np

RESULT_FILES = ("result.npz", "summary.json")
REQUIRED_ARRAYS = ("t", "load_states", "load_controls", "agent_states", "agent_controls",
                   "violation_history", "cost_history")


class OutputExistsError(FileExistsError):
    """The run directory already holds results and --force was not given."""


class ResultFileError(ValueError):
    """A result file that is missing, truncated or not in the jaxadmm format."""


def atomic_write_bytes(path: pathlib.Path, write) -> None:
    """Call write(file_object) on a temporary file next to path, fsync it, rename it to path."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise


def write_json(path, obj) -> None:
    atomic_write_bytes(path, lambda f: f.write((json.dumps(obj, indent=2) + "\n").encode()))


def write_npz(path, arrays: dict) -> None:
    atomic_write_bytes(path, lambda f: np.savez(f, **arrays))


def result_arrays(solution) -> dict:
    """The arrays of result.npz from a `solver.Solution`."""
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
    for key in ("penalty", "primal_residual", "dual_residual", "cable_length_error"):
        if key in h:
            arrays[f"{key}_history"] = h[key]
    if solution.iterates is not None:
        arrays["iterate_load_states"], arrays["iterate_agent_states"] = solution.iterates
    return arrays


def check_writable(directory, force: bool = False) -> pathlib.Path:
    """Refuse a directory that already holds results unless force."""
    directory = pathlib.Path(directory)
    if directory.exists() and not directory.is_dir():
        raise OutputExistsError(f"{directory}: exists and is not a directory")
    existing = [n for n in RESULT_FILES if (directory / n).exists()]
    if existing and not force:
        raise OutputExistsError(f"{directory}: already holds {', '.join(existing)} "
                                "(use --force to overwrite)")
    return directory


def save(solution, directory, force: bool = False, figures: bool = True) -> pathlib.Path:
    """Write result.npz, summary.json (and figures) of a solution into directory."""
    directory = check_writable(directory, force)
    directory.mkdir(parents=True, exist_ok=True)
    write_npz(directory / "result.npz", result_arrays(solution))
    if figures:
        from jaxadmm import plots

        plots.save_figures([solution], directory)
    write_json(directory / "summary.json", solution.summary())  # last: marks a complete run
    return directory


def load_result(directory) -> tuple[dict, dict]:
    """Read back (arrays, summary) of a run directory, checking the schema."""
    directory = pathlib.Path(directory)
    npz, js = directory / "result.npz", directory / "summary.json"
    for f in (npz, js):
        if not f.is_file():
            raise ResultFileError(f"{f}: missing")
    try:
        with np.load(npz, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile.BadZipFile, ValueError, OSError, EOFError
        raise ResultFileError(f"{npz}: not a readable result file ({type(e).__name__})") from None
    try:
        summary = json.loads(js.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ResultFileError(f"{js}: not valid JSON ({e})") from None
    missing = [k for k in REQUIRED_ARRAYS if k not in arrays]
    if missing:
        raise ResultFileError(f"{npz}: missing arrays {', '.join(missing)}")
    if not isinstance(summary, dict) or "model" not in summary or "status" not in summary:
        raise ResultFileError(f"{js}: not a jaxadmm summary (no status/model)")
    N = arrays["t"].shape[0]
    if arrays["load_states"].shape[0] != N or arrays["agent_states"].shape[1] != N:
        raise ResultFileError(f"{npz}: state arrays disagree with t ({N} knots)")
    return arrays, summary
