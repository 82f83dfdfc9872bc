"""JAX's persistent compilation cache, so a repeated run of the same problem shape skips XLA
compilation. Directory: $JAXADMM_CACHE_DIR, else ~/.cache/jaxadmm/xla; JAXADMM_NO_CACHE=1
turns it off."""

from __future__ import annotations

import os
import pathlib

import jax

_enabled = False


def enable_compilation_cache() -> str | None:
    """Turn the cache on (idempotent); returns its directory, or None when disabled."""
    global _enabled
    if os.environ.get("JAXADMM_NO_CACHE") == "1":
        return None
    path = os.environ.get("JAXADMM_CACHE_DIR") or str(
        pathlib.Path.home() / ".cache" / "jaxadmm" / "xla"
    )
    if not _enabled:
        pathlib.Path(path).mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        _enabled = True
    return path
