"""Shared by the benchmark scripts: the median wall time of a JAX call after a warm-up."""

import statistics
import time

import jax


def median_time(fn, repeats):
    """Call fn() once to warm up, then `repeats` times; -> (median seconds, last output).

    Every call is timed up to `jax.block_until_ready` of its output.
    """
    out = jax.block_until_ready(fn())
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def dump_rows(path, rows):
    """Write benchmark rows as JSON when a path is given (the scripts' --json option)."""
    if path:
        import json

        with open(path, "w") as f:
            json.dump(rows, f, indent=2)
