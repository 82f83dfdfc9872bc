"""The outcome of a batch (`BatchResult`) and its files: batch.npz (every problem's
result.npz arrays stacked on a leading problem axis), batch_summary.json and the figures,
each written atomically (`jaxadmm.app.results`)."""

from __future__ import annotations

import dataclasses
import math
import pathlib

import numpy as np

from jaxadmm.app import results as io
from jaxadmm.app.config import BATCH_RANGES, Config

BATCH_FILES = io.BATCH_FILES
BATCH_FIGURES = io.BATCH_FIGURES


@dataclasses.dataclass
class BatchResult:
    """The outcome of `solve_batch`: one `Solution` per problem (solutions[i]), the sampled
    parameters (samples: dict of (M, ...) arrays) and the timings.

    compile_time_s: the one compilation (lower + compile, first chunk's shape);
    solve_time_s: the compiled calls of all chunks, transfers included (the pads too);
    build_time_s: sampling, configs and problem arrays on the host; certify_time_s: every
    problem's first-order certificate (each solution's optimality), compilation included.
    Each solution's own solve_time_s is its share of the compiled calls it took part in
    (`schedulers`: loop, its own call), its compile_time_s the batch's.
    """

    config: Config
    method: str
    seed: int
    samples: dict
    solutions: list
    compile_time_s: float
    solve_time_s: float
    build_time_s: float
    chunk_size: int
    devices: int
    scheduler: str = "chunks"
    lane_iterations: int = 0
    certify_time_s: float = 0.0

    @property
    def lane_utilisation(self) -> float:
        """Outer iterations the problems needed / lane iterations computed (1: no lane ever
        waited; the chunks scheduler makes lanes wait for the slowest of their chunk)."""
        used = sum(solve_iterations(s) for s in self.solutions)
        return used / self.lane_iterations if self.lane_iterations else math.nan

    @property
    def num_retried(self) -> int:
        """Problems that ADMM solved a second time (`solve.with_retry`)."""
        return sum(getattr(s, "retry", None) is not None for s in self.solutions)

    @property
    def num_problems(self) -> int:
        return len(self.solutions)

    @property
    def num_converged(self) -> int:
        return sum(bool(s.converged) for s in self.solutions)

    @property
    def success_rate(self) -> float:
        return self.num_converged / self.num_problems

    @property
    def problems_per_second(self) -> float:
        return self.num_problems / self.solve_time_s if self.solve_time_s > 0 else math.inf

    def summary(self) -> dict:
        """The batch_summary.json object."""
        problems = []
        for i, s in enumerate(self.solutions):
            entry = io.summary(s)
            entry["index"] = i
            entry["sampled"] = {k: v[i] for k, v in self.samples.items()}
            problems.append(entry)
        return {
            "problems": problems,
            "num_problems": self.num_problems,
            "num_converged": self.num_converged,
            "num_realizable": sum(bool(e["cables"]["realizable"]) for e in problems),
            "num_stationary": sum(bool((e["optimality"] or {}).get("passed")) for e in problems),
            "success_rate": self.success_rate,
            "solve_time_s": self.solve_time_s,
            "problems_per_second": self.problems_per_second,
            "compile_time_s": self.compile_time_s,
            "build_time_s": self.build_time_s,
            "certify_time_s": self.certify_time_s,
            "chunk_size": self.chunk_size,
            "scheduler": self.scheduler,
            "lane_iterations": self.lane_iterations,
            "num_retried": self.num_retried,
            "lane_utilisation": self.lane_utilisation,
            "devices": self.devices,
            "method": self.method,
            "seed": self.seed,
            "config": self.config.name,
            "ranges": {k: self.config.batch[k] for k in BATCH_RANGES},
        }

    def arrays(self) -> dict:
        """The batch.npz arrays: `results.result_arrays` of every problem stacked on a leading
        axis M (histories NaN-padded to the longest), status, outer_iterations, cost,
        max_violation, converged (M,), and the sampled parameters."""
        per = [io.result_arrays(s) for s in self.solutions]
        out = {}
        for key in per[0]:
            parts = [p[key] for p in per]
            if key.endswith("_history") or key.startswith("iterate_"):
                K = max(a.shape[0] for a in parts)
                parts = [
                    np.concatenate([a, np.full((K - a.shape[0],) + a.shape[1:], np.nan)])
                    for a in parts
                ]
            out[key] = np.stack(parts)
        out["status"] = np.array([s.status_code for s in self.solutions], np.int32)
        out["converged"] = np.array([s.converged for s in self.solutions])
        out["outer_iterations"] = np.array([s.outer_iterations for s in self.solutions], np.int32)
        out["cost"] = np.array([s.cost for s in self.solutions])
        out["max_violation"] = np.array([s.max_violation for s in self.solutions])
        for k, v in self.samples.items():
            out[k] = np.asarray(v)
        return out


def solve_iterations(s) -> int:
    """The outer iterations a problem's solves took: with ADMM's second solve
    (`solve.with_retry`) both solves'."""
    retry = getattr(s, "retry", None)
    if retry is None:
        return s.outer_iterations
    return retry["first"]["outer_iterations"] + retry["retry"]["outer_iterations"]


def check_writable(directory, force: bool = False) -> pathlib.Path:
    """As `results.check_writable`, for the batch files. Raises results.OutputExistsError."""
    directory = pathlib.Path(directory)
    io.check_writable(directory, force=True)
    existing = [n for n in BATCH_FILES if (directory / n).exists()]
    if existing and not force:
        raise io.OutputExistsError(
            f"{directory}: already holds {', '.join(existing)} (use --force to overwrite)"
        )
    return directory


def save_batch(
    result: BatchResult, directory, force: bool = False, figures: bool = True
) -> pathlib.Path:
    """Write batch.npz, batch_summary.json and the figures (batch_success.png: success against
    each sampled parameter that varies; batch_distributions.png: histograms of outer
    iterations, cost and solve time), each file atomically; batch_summary.json last (an old
    one is removed first), so it marks a complete batch. Refuses (results.OutputExistsError)
    a directory holding a batch unless force."""
    directory = check_writable(directory, force)
    directory.mkdir(parents=True, exist_ok=True)
    arrays, summary = result.arrays(), result.summary()
    (directory / io.BATCH_SUMMARY_JSON).unlink(missing_ok=True)
    io.write_npz(directory / io.BATCH_NPZ, arrays)
    if figures:
        save_figures(result, directory)
    io.write_json(directory / io.BATCH_SUMMARY_JSON, summary)
    return directory


def save_figures(result: BatchResult, directory) -> None:
    """batch_success.png and batch_distributions.png (`plots`), each written atomically."""
    from jaxadmm.app import plots  # matplotlib: only when figures are asked for

    directory = pathlib.Path(directory)
    success, distributions = (directory / name for name in BATCH_FIGURES)
    plots.batch_success_figure(result, success, io.write_bytes)
    plots.batch_distributions_figure(result, distributions, io.write_bytes)
