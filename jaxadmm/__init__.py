"""jaxadmm: distributed trajectory optimization (ADMM over batched iLQR) for teams of robots
carrying a cable-suspended load, in JAX.

    import jaxadmm
    config = jaxadmm.load_config("configs/r19_3quad.toml", ["solver.method=admm"])
    solution = jaxadmm.solve(config)          # -> jaxadmm.Solution
    jaxadmm.save(solution, "runs/r19_3quad")  # result.npz, summary.json, figures

The package face is lazy: `import jaxadmm` imports neither JAX's solvers, the batch layer nor
the viewer until a name is used, and it leaves JAX's global settings alone (float64 is
enabled only inside a solve whose config asks for it, `problem.dtype`).

Layers (each imports only those below it): `jaxadmm.core` (one trajectory),
`jaxadmm.models`, `jaxadmm.team`, `jaxadmm.app` (config, solve, results, batch, CLI),
`jaxadmm.viewer`.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

# public name -> (module, attribute); attribute None: the module itself
_EXPORTS = {
    "Config": ("jaxadmm.app.config", "Config"),
    "ConfigError": ("jaxadmm.app.config", "ConfigError"),
    "load_config": ("jaxadmm.app.config", "load_config"),
    "OutputExistsError": ("jaxadmm.app.results", "OutputExistsError"),
    "ResultFileError": ("jaxadmm.app.results", "ResultFileError"),
    "load_result": ("jaxadmm.app.results", "load_result"),
    "save": ("jaxadmm.app.results", "save"),
    "Solution": ("jaxadmm.app.solve", "Solution"),
    "solve": ("jaxadmm.app.solve", "solve"),
    "Status": ("jaxadmm.core.status", "Status"),
    "batch": ("jaxadmm.app.batch", None),
    "mpc": ("jaxadmm.app.mpc", "run"),
    "ClosedLoop": ("jaxadmm.app.mpc", "ClosedLoop"),
    "save_closed_loop": ("jaxadmm.app.mpc_results", "save"),
}

__all__ = sorted(k for k in _EXPORTS if k != "batch")


def __getattr__(name: str):
    try:
        module, attribute = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'jaxadmm' has no attribute {name!r}") from None
    value = importlib.import_module(module)
    if attribute is not None:
        value = getattr(value, attribute)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + list(_EXPORTS))
