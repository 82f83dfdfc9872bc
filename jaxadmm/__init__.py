"""jaxadmm: distributed trajectory optimization (ADMM over batched iLQR) for teams of robots
carrying a cable-suspended load, in JAX.

    import jaxadmm
    config = jaxadmm.load_config("configs/r19_3quad.toml", ["solver.method=admm"])
    solution = jaxadmm.solve(config)          # -> jaxadmm.Solution
    jaxadmm.save(solution, "runs/r19_3quad")  # result.npz, summary.json, figures

Importing jaxadmm enables 64-bit floats in JAX (the solvers default to float64).
"""

import jax

jax.config.update("jax_enable_x64", True)

from jaxadmm.config import Config, ConfigError, load_config  # noqa: E402
from jaxadmm.io import OutputExistsError, ResultFileError, load_result, save  # noqa: E402
from jaxadmm.solver import Solution, solve  # noqa: E402
from jaxadmm.status import Status  # noqa: E402
from jaxadmm import batch  # noqa: E402,F401  (jaxadmm.batch.solve_batch)

__all__ = ["Config", "ConfigError", "OutputExistsError", "ResultFileError", "Solution", "Status",
           "load_config", "load_result", "save", "solve"]
__version__ = "0.1.0"
