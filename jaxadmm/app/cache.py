"""Caches that make a repeated CLI run start fast.

Two layers, both under one directory ($JAXADMM_CACHE_DIR, else ~/.cache/jaxadmm;
JAXADMM_NO_CACHE=1 turns both off):

- xla/: JAX's persistent compilation cache. A program whose HLO was compiled before is loaded
  instead of compiled by XLA.
- exported/: serialised traced programs (`jax.export`). Tracing and lowering a solver of
  this size costs seconds of Python; `compiled(fn, args, static)` stores the lowered program of
  `fn(*args, **static)` under a key of everything it depends on (the package source, the JAX
  version, the platform, the precision, the static arguments, the argument tree and its shapes
  and dtypes), so a later process with the same key deserialises it and skips tracing. Its
  compile then hits the XLA cache.

A key mismatch or an unreadable entry falls back to tracing (and rewrites the entry); an
entry is written atomically, so concurrent runs see either none or a whole one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import os
import pathlib
import pickle
import tempfile
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

_enabled = False
_SOURCE_DIGEST: str | None = None


def cache_root() -> pathlib.Path | None:
    """The cache directory, or None when JAXADMM_NO_CACHE=1."""
    if os.environ.get("JAXADMM_NO_CACHE") == "1":
        return None
    path = os.environ.get("JAXADMM_CACHE_DIR")
    return pathlib.Path(path) if path else pathlib.Path.home() / ".cache" / "jaxadmm"


def point_compilation_cache(directory: str | os.PathLike) -> None:
    """Point JAX's persistent compilation cache at `directory`, caching every program that
    takes half a second or more to compile (whatever its size)."""
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


def enable_compilation_cache() -> str | None:
    """Turn JAX's persistent compilation cache on (idempotent); returns the cache directory,
    or None when disabled."""
    global _enabled
    root = cache_root()
    if root is None:
        return None
    xla = root / "xla"
    if not _enabled:
        xla.mkdir(parents=True, exist_ok=True)
        point_compilation_cache(xla)
        _enabled = True
    return str(root)


def source_digest() -> str:
    """SHA-256 of every Python file of the package (a traced program depends on all of it)."""
    global _SOURCE_DIGEST
    if _SOURCE_DIGEST is None:
        h = hashlib.sha256()
        package = pathlib.Path(__file__).resolve().parents[1]
        for path in sorted(package.rglob("*.py")):
            h.update(str(path.relative_to(package)).encode())
            h.update(path.read_bytes())
        _SOURCE_DIGEST = h.hexdigest()
    return _SOURCE_DIGEST


@dataclasses.dataclass
class Compiled:
    """A compiled program with the calling convention of the function it came from:
    `compiled(*args)` takes the array arguments (the same pytree as at compile time) and
    returns the function's output pytree. trace_s: time spent tracing and lowering (0 on an
    exported-cache hit), compile_s: XLA compile (or load from its cache), cache_hit: whether
    the traced program came from the exported cache."""

    executable: Any
    out_tree: Any
    trace_s: float
    compile_s: float
    cache_hit: bool

    def __call__(self, *args):
        leaves = _array_leaves(args)[0]
        return jax.tree.unflatten(self.out_tree, self.executable(*leaves))


def _array_leaves(args):
    """The leaves of args as arrays (Python scalars become weakly typed 0-d arrays, as jit
    treats them) and the tree."""
    leaves, tree = jax.tree.flatten(args)
    return [x if hasattr(x, "shape") else jnp.asarray(x) for x in leaves], tree


def _key(name: str, leaves, in_tree, static: dict) -> str:
    parts = [
        name,
        source_digest(),
        jax.__version__,
        jax.default_backend(),
        str(jax.config.jax_enable_x64),
        repr(sorted(static.items())),
        str(in_tree),
        repr(
            [(tuple(x.shape), str(x.dtype), bool(getattr(x, "weak_type", False))) for x in leaves]
        ),
    ]
    return hashlib.sha256("\x00".join(parts).encode()).hexdigest()


def _write_atomic(path: pathlib.Path, payload: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise


def compiled(
    name: str, fn: Callable, args: tuple, static: dict | None = None, serializable: bool = True
) -> Compiled:
    """Compile `fn(*args, **static)` (fn: a plain or jitted function; args: a tuple of array
    pytrees; static: the static keyword arguments, hashable, with stable reprs).

    With the caches on (`enable_compilation_cache`, as the CLI does) and `serializable`
    (programs with host callbacks are not), the traced program is taken from or stored in the
    exported cache; otherwise, or when exporting fails, fn is traced as usual. Entries are
    pickles in the user's own cache directory.
    """
    static = static or {}
    leaves, in_tree = _array_leaves(args)
    root = cache_root() if (serializable and _enabled) else None
    path = (
        None if root is None else root / "exported" / f"{_key(name, leaves, in_tree, static)}.bin"
    )

    t0 = time.perf_counter()
    exported, out_tree = _read_entry(path) if path is not None else (None, None)
    hit = exported is not None
    if not hit:
        trees = {}

        def flat(*xs):
            out = fn(*jax.tree.unflatten(in_tree, xs), **static)
            out_leaves, trees["out"] = jax.tree.flatten(out)
            return out_leaves

        specs = [
            jax.ShapeDtypeStruct(x.shape, x.dtype, weak_type=getattr(x, "weak_type", False))
            for x in leaves
        ]
        if path is not None:
            try:
                exported = jax.export.export(jax.jit(flat))(*specs)
                payload = pickle.dumps({"exported": exported.serialize(), "out_tree": trees["out"]})
            except Exception:  # not serialisable: trace as usual
                exported = None
            else:
                with contextlib.suppress(OSError):  # an unwritable cache: this run goes on
                    _write_atomic(path, payload)
        if exported is None:
            lowered = jax.jit(flat).lower(*specs)
        out_tree = trees["out"]  # set by tracing flat (in export or in lower)
    if exported is not None:
        lowered = jax.jit(exported.call).lower(*leaves)
    trace_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    executable = lowered.compile()
    return Compiled(executable, out_tree, trace_s, time.perf_counter() - t1, hit)


def _read_entry(path: pathlib.Path):
    """(Exported, out_tree) stored at path, or (None, None) when there is none or it cannot be
    read (another version's entry, a damaged file)."""
    if not path.exists():
        return None, None
    try:
        entry = pickle.loads(path.read_bytes())
        return jax.export.deserialize(entry["exported"]), entry["out_tree"]
    except Exception:
        return None, None
