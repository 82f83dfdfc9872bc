"""Start-up: wall time of repeated `jaxadmm solve` runs, as a user meets it.

Each row runs the CLI in a fresh process (`python -m jaxadmm solve CONFIG --out DIR --quiet`)
with its own cache directory ($JAXADMM_CACHE_DIR): "first" with an empty cache (trace, lower,
XLA compile, solve, write), "cached" the same command again (the traced program from the
exported cache, the executable from XLA's cache), as the median of --repeats runs. The
baselines in the same run: `python -c "import jax"` and `python -c "import jaxadmm"` (the lazy
package face) and the first run with the caches off (JAXADMM_NO_CACHE=1). The compile column
is the compile_time_s of summary.json (tracing, lowering and compiling, or loading them).

    python experiments/startup.py                      # built-in default (R19 C), 5 repeats
    python experiments/startup.py --config configs/ral20_doorway.toml --repeats 3
    python experiments/startup.py --quick              # a small problem, 1 repeat (tests)
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import tempfile
import time

import common

# quick mode: a small problem, as an overlay file handed to the CLI
QUICK = """
[problem]
knots = 5

[solver]
max_outer_iterations = 3
inner_max_iterations = 5
"""


def timed(cmd, env) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=common.ROOT)
    wall = time.perf_counter() - t0
    if proc.returncode not in (0, 1):  # 1: solved but not converged (still written)
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return wall


def run_cli(config, out, env, extra) -> tuple[float, float]:
    """One `jaxadmm solve`: (wall seconds, summary.json compile_time_s)."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [common.PYTHON, "-m", "jaxadmm", "solve", *([config] if config else [])]
    wall = timed(cmd + ["--out", out, "--quiet", "--force", *extra], env)
    with open(os.path.join(out, "summary.json")) as f:
        return wall, json.load(f)["compile_time_s"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="config path (default: built-in default)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    config = str(common.config_path(args.config)) if args.config else None
    repeats = 1 if args.quick else args.repeats
    work = tempfile.mkdtemp(prefix="jaxadmm-startup-")
    extra = []
    if args.quick:
        config = config or str(common.CONFIGS / "r19_3di_3d.toml")
        quick = os.path.join(work, "quick.toml")
        with open(quick, "w") as f:
            f.write(QUICK)
        extra = ["--overlay", quick]
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    env.pop("JAXADMM_NO_CACHE", None)
    env["JAXADMM_CACHE_DIR"] = os.path.join(work, "cache")
    out = os.path.join(work, "run")
    rows = []
    try:
        for label, code in (("import jax", "import jax"), ("import jaxadmm", "import jaxadmm")):
            walls = [timed([common.PYTHON, "-c", code], env) for _ in range(repeats)]
            rows.append(dict(run=label, wall_s=statistics.median(walls), compile_s=None))
        off = dict(env, JAXADMM_NO_CACHE="1")
        wall, comp = run_cli(config, out, off, extra)
        rows.append(dict(run="solve, caches off", wall_s=wall, compile_s=comp))
        wall, comp = run_cli(config, out, env, extra)
        rows.append(dict(run="solve, first (empty cache)", wall_s=wall, compile_s=comp))
        cached = [run_cli(config, out, env, extra) for _ in range(repeats)]
        rows.append(
            dict(
                run=f"solve, cached (median of {repeats})",
                wall_s=statistics.median(w for w, _ in cached),
                compile_s=statistics.median(c for _, c in cached),
            )
        )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    fmt = lambda v: "" if v is None else f"{v:.2f}"
    print(f"config: {config or 'built-in default'}")
    print(
        common.markdown_table(
            ["run", "wall s", "compile s"],
            [[r["run"], fmt(r["wall_s"]), fmt(r["compile_s"])] for r in rows],
        )
    )
    return rows


if __name__ == "__main__":
    main()
