"""The package face: `import jaxadmm` is lazy and leaves JAX's global settings alone; a solve
runs in its config's precision (problem.dtype). Run in fresh interpreters (conftest turns
float64 on for the test process itself)."""

import subprocess
import sys

from conftest import CONFIGS, ROOT


def run(code: str) -> str:
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
        env={"JAX_PLATFORMS": "cpu", "JAXADMM_NO_CACHE": "1", "PATH": "/usr/bin:/bin"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_import_is_lazy():
    out = run(
        "import sys, jaxadmm\n"
        "heavy = [m for m in ('jax', 'matplotlib', 'viser', 'jaxadmm.app.batch',"
        " 'jaxadmm.viewer') if m in sys.modules]\n"
        "print(heavy, sorted(jaxadmm.__all__))\n"
    )
    assert out.startswith("[] ")
    assert "'solve'" in out and "'load_config'" in out


def test_solve_uses_the_config_precision_and_leaves_x64_off():
    small = "['problem.knots=5', 'solver.max_outer_iterations=3']"
    out = run(
        "import jax, jaxadmm\n"
        f"c = jaxadmm.load_config({str(CONFIGS / 'r19_3di_3d.toml')!r}, {small})\n"
        "s64 = jaxadmm.solve(c)\n"
        f"s32 = jaxadmm.solve(jaxadmm.load_config({str(CONFIGS / 'r19_3di_3d.toml')!r},"
        f" {small} + ['problem.dtype=float32']))\n"
        "print(s64.agent_states.dtype, s32.agent_states.dtype, jax.config.jax_enable_x64,"
        " jax.numpy.zeros(1).dtype)\n"
    )
    assert out.split() == ["float64", "float32", "False", "float32"]
