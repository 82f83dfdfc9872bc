"""Shared by the experiment scripts: paths, configs with overlays, float64, timing, tables.

Every script in experiments/ imports this module (`import common`) and nothing from the other
scripts. Run a script as `python experiments/NAME.py` (its folder is then on `sys.path`) or
import it with experiments/ on `sys.path` (as tests/test_experiments.py does). This module is
the one place that sets up paths: ROOT, CONFIGS, OVERLAYS, and the experiments/ folder itself
on `sys.path` (for `from baselines import ipopt_joint`).

Configs: `load(name, overlays, overrides, quick)` reads configs/NAME.toml (None: the built-in
default) with overlays from configs/overlays/ (`R19_BUDGET`, `R19_TUNED`, `BATCH_TUNED`, ...,
or a schedule of `SCHEDULES`), then a script's quick-mode settings (a partial config, a dict
of sections) when quick mode is on, then `--set`-style overrides.

Precision: `import jaxadmm` leaves JAX's float64 switch alone and `jaxadmm.solve` turns it on
only around its own solve (`jaxadmm.app.build.precision`). A script that builds problems with
`jaxadmm.app.build.from_config` and calls the team solvers (`jaxadmm.team.admm.solve`,
`jaxadmm.team.joint.solve`, `jaxadmm.core.ilqr.solve`) itself calls `enable_x64()` once after
its imports.
"""

from __future__ import annotations

import json
import pathlib
import re
import resource
import statistics
import sys
import time

PYTHON = sys.executable  # the interpreter running the experiment (for child processes)
EXPERIMENTS = pathlib.Path(__file__).resolve().parent
ROOT = EXPERIMENTS.parent
CONFIGS = ROOT / "configs"
OVERLAYS = CONFIGS / "overlays"
TESTS = ROOT / "tests"
if str(EXPERIMENTS) not in sys.path:
    sys.path.insert(0, str(EXPERIMENTS))

# overlays (configs/overlays/*.toml)
R19_BUDGET = OVERLAYS / "r19_budget.toml"  # 300 outer iterations, max|c| <= 1e-4
R19_TUNED = OVERLAYS / "r19_tuned.toml"  # the tuned schedule with the team presolve
BATCH_TUNED = OVERLAYS / "batch_tuned.toml"  # the batch experiments' schedule
# the RAL20 paper's ADMM stop (max violation alone, the dual test off); the configs ship joint
RAL20_PAPER_STOP = OVERLAYS / "ral20_paper_stop.toml"
BATCH_CAPS = OVERLAYS / "batch_caps.toml"  # small inner caps for batched solves
BENCH_FORMATIONS = OVERLAYS / "bench_formations.toml"  # experiments/bench.py's formations
BATCH_PERTURBED = OVERLAYS / "batch_perturbed.toml"  # formations around the R19 ones

R19_RELAXED = OVERLAYS / "r19_relaxed.toml"  # R19's free cable-force vectors (not flyable)

# the ADMM settings of the R19 experiments, each with the same stopping budget: "report", the
# report's relaxation and its own schedule (mu0, phi, tolerances of R19 section 3, one overlay
# per experiment, `report_overlay`); "tuned", the tuned schedule on the relaxation; "default",
# the config as shipped (cable forces along the cables, the tuned schedule)
SCHEDULES = {
    "tuned": (R19_RELAXED, R19_BUDGET, R19_TUNED),
    "default": (R19_BUDGET,),
}


def report_overlay(name):
    """configs/overlays/r19_report_EXP.toml of an R19 config name (r19_EXP)."""
    return OVERLAYS / f"r19_report_{name.removeprefix('r19_')}.toml"


def schedule(name, which):
    """The overlays of schedule `which` ("report" or a key of SCHEDULES) for R19 config NAME."""
    if which == "report":
        return (report_overlay(name), R19_BUDGET)
    return SCHEDULES[which]


def config_path(name):
    """configs/NAME.toml for a bare name; a path (a name with a folder or a .toml suffix)
    and None (the built-in default) as they are."""
    if name is None:
        return None
    path = pathlib.Path(name)
    if path.suffix == ".toml" or len(path.parts) > 1:
        return name
    return CONFIGS / f"{name}.toml"


def load(name=None, overlays=(), overrides=None, quick=None):
    """jaxadmm.load_config(configs/NAME.toml, overrides, overlays + [quick]).

    name: a config name (configs/NAME.toml), a path, or None (the built-in default);
    overlays: overlay paths (or dicts of sections), in order; quick: a script's quick-mode
    settings (a dict of sections) layered last, or None; overrides: 'section.key=value'
    strings or {(section, key): value}, applied after every overlay.
    """
    import jaxadmm

    layers = list(overlays) + ([quick] if quick else [])
    return jaxadmm.load_config(config_path(name), overrides, layers)


def generated_teams():
    """tests/team_generator.py's TEAMS: the seeded teams that are in no config (a list of
    `GeneratedTeam(name, base, overrides)`), loaded from its file."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("team_generator", TESTS / "team_generator.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.TEAMS


def enable_x64():
    """64-bit floats on for this process (jax_enable_x64), for scripts that build float64
    problems and call the team solvers themselves."""
    import jax

    jax.config.update("jax_enable_x64", True)


def median_time(fn, repeats):
    """Call fn() once to warm up, then `repeats` times; -> (median seconds, last output).

    Every call is timed up to `jax.block_until_ready` of its output.
    """
    import jax

    out = jax.block_until_ready(fn())
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def first_and_median(fn, args, repeats: int):
    """fn(*args) once (compile and first call), then `repeats` more times, each up to
    `jax.block_until_ready`. -> (last output, first call s, median s of the repeats)."""
    import jax
    import numpy as np

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return out, first_s, float(np.median(times))


def reset_peak_rss() -> bool:
    """Lower this process's peak resident set size (Linux's VmHWM) to its current size, so that
    `peak_rss_mb` then reports the peak since this call (writes "5" to /proc/self/clear_refs).
    -> False where that is not possible (`peak_rss_mb` then reports the lifetime peak)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_rss_mb() -> float:
    """This process's peak resident set size in MB: since the last `reset_peak_rss` (Linux's
    VmHWM), else over its lifetime (getrusage's ru_maxrss)."""
    try:
        with open("/proc/self/status") as f:
            return int(re.search(r"VmHWM:\s+(\d+) kB", f.read()).group(1)) / 1024
    except (OSError, AttributeError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def loop_solves(configs, method="admm"):
    """The single-problem ADMM solve, compiled once (as `jaxadmm.solve` compiles it), called on
    each problem in turn. -> (per-problem dicts, compile time). Only the compiled calls are
    timed (jaxadmm.solve would also re-trace and re-build each problem on the host)."""
    import jax
    import numpy as np

    from jaxadmm.app import build
    from jaxadmm.app import solve as solver
    from jaxadmm.core.status import Status
    from jaxadmm.team import admm

    config = configs[0]
    settings = solver.admm_settings(config)
    static = solver.admm_static(config, method)
    team, data, guess = build.from_config(config)
    t0 = time.perf_counter()
    compiled = admm.solve.lower(team, data, guess.UL, guess.UA, settings, **static).compile()
    t_compile = time.perf_counter() - t0
    out = []
    for c in configs:
        team_i, data, guess = build.from_config(c)
        assert team_i == team
        t0 = time.perf_counter()
        sol = jax.block_until_ready(compiled(data, guess.UL, guess.UA, settings))
        dt = time.perf_counter() - t0
        out.append(
            dict(
                time_s=dt,
                converged=int(sol.status) == Status.CONVERGED,
                status=int(sol.status),
                XA=np.asarray(sol.XA),
                cost=float(sol.cost),
                outer=int(sol.outer_iterations),
            )
        )
    return out, t_compile


def joint_solve(config, UL0=None, UA0=None, compiled=None):
    """The joint AL-iLQR of `config` (`jaxadmm.team.joint.solve`, the config's joint settings)
    from the initial controls UL0, UA0 (None: the config's guess), timed after compilation.

    compiled: None (compile here) or fn(key, lower) -> the compiled program, for a caller that
    keeps programs by key (lower() gives the lowered program). -> dict(status, converged,
    cost, violation, outer, solve_s)."""
    import jax
    import numpy as np

    from jaxadmm.app import build
    from jaxadmm.app import solve as solver
    from jaxadmm.core.status import Status
    from jaxadmm.team import joint
    from jaxadmm.team import model as tm

    s = config.solver
    with build.precision(config):
        team, data, guess = build.from_config(config)
        settings = solver.joint_settings(config)
        static = dict(
            max_outer_iterations=s["max_outer_iterations"],
            inner_max_iterations=s["joint_inner_max_iterations"],
        )
        dtype = guess.UL.dtype
        UL0 = guess.UL if UL0 is None else np.asarray(UL0, dtype)
        UA0 = guess.UA if UA0 is None else np.asarray(UA0, dtype)
        lower = lambda: joint.solve.lower(team, data, UL0, UA0, settings, **static)
        key = ("joint", team, tuple(sorted(static.items())))
        program = lower().compile() if compiled is None else compiled(key, lower)
        t0 = time.perf_counter()
        sol, XL, UL, XA, UA = jax.block_until_ready(program(data, UL0, UA0, settings))
        t_solve = time.perf_counter() - t0
        violation, status = float(sol.max_violation), int(sol.status)
        return dict(
            status=Status(status).label,
            converged=status == Status.CONVERGED and bool(np.isfinite(violation)),
            cost=float(tm.team_cost(team, data, XL, UL, XA, UA)),
            violation=violation,
            outer=int(sol.outer_iterations),
            solve_s=t_solve,
        )


def markdown_table(header, rows) -> str:
    """A Markdown table: header, a list of column titles; rows, lists of cell strings."""
    line = lambda cells: "| " + " | ".join(cells) + " |"
    return "\n".join([line(header), "|" + "---|" * len(header)] + [line(cells) for cells in rows])


def child_json(script, args):
    """Run `script` (a path) in a child process of this interpreter with `args` + `--json
    FILE` and return the JSON it wrote there, or None if it failed (the scripts run each
    problem in a process of its own: a process keeps the memory maps of every program it
    compiled, about a thousand per ADMM program on CPU, and a whole study compiles more than
    the kernel's default limit of 65530 maps allows one process). -> (object or None, exit
    status)."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "rows.json"
        cmd = [PYTHON, str(script), *map(str, args), "--json", str(path)]
        rc = subprocess.run(cmd, check=False).returncode
        if rc != 0 or not path.exists():
            return None, rc
        return json.loads(path.read_text()), rc


def dump_rows(path, rows):
    """Write result rows as JSON when a path is given (the scripts' --json option)."""
    if path:
        with open(path, "w") as f:
            json.dump(rows, f, indent=2)
