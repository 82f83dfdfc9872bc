"""The package is layered: each module imports only jaxadmm modules of its own layer or below.

core (one trajectory) < models < team < app < viewer. Two stated exceptions: the CLI (the
entry point) dispatches to the viewer, and the viewer reads result files through
`jaxadmm.app.results` only.
"""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "jaxadmm"
RANK = {"core": 0, "models": 1, "team": 2, "app": 3, "viewer": 4}
ALLOWED_UPWARD = {("jaxadmm.app.cli", "jaxadmm.viewer")}
VIEWER_MAY_IMPORT = {"jaxadmm.app.results"}


def module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported(path: pathlib.Path) -> set[str]:
    """Every jaxadmm module named by an import statement anywhere in the file (function-level
    imports included); relative imports resolved."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            out.update(f"{base}.{a.name}" for a in node.names)
            out.add(base)
    return {m for m in out if m == "jaxadmm" or m.startswith("jaxadmm.")}


def layer(module: str):
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in RANK else None


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if layer(module_name(p)))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: module_name(p))
def test_imports_respect_layers(path):
    me = module_name(path)
    for target in sorted(imported(path)):
        other = layer(target)
        if other is None:  # the package face or a public name of it
            assert me == "jaxadmm", f"{me} imports the package face ({target})"
            continue
        if me.startswith("jaxadmm.viewer") and layer(target) == "app":
            assert any(target.startswith(m) for m in VIEWER_MAY_IMPORT), (me, target)
            continue
        if any(me == a and target.startswith(b) for a, b in ALLOWED_UPWARD):
            continue
        assert RANK[other] <= RANK[layer(me)], f"{me} ({layer(me)}) imports {target} ({other})"


def test_core_never_imports_team_or_app():
    core = [p for p in MODULES if layer(module_name(p)) == "core"]
    assert core, "no core modules found"
    for path in core:
        bad = {t for t in imported(path) if layer(t) in ("team", "app", "viewer")}
        assert not bad, (module_name(path), bad)


def test_checker_sees_a_violation(tmp_path):
    """The import scan finds a function-level import (a checker that cannot fail proves
    nothing)."""
    f = PACKAGE / "core" / "ilqr.py"
    assert "jaxadmm.core.status" in imported(f)
    probe = PACKAGE / "core" / "_probe_layers.py"
    try:
        probe.write_text("def f():\n    from jaxadmm.team import admm\n")
        assert "jaxadmm.team.admm" in imported(probe)
    finally:
        probe.unlink()
