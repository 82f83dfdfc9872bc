"""The configuration reference (docs/configuration.md), generated from the config schema.

    python -m jaxadmm.app.config_docs > docs/configuration.md    # or: --write
    python -m jaxadmm.app.config_docs --check                    # exit 1 when the file is stale

`render()` reads `jaxadmm.app.config.SCHEMA` (every section, every key and every attribute of
its `Field`) and the docstring of `load_config` when it is called, so the page follows the
schema as it is, not as it was when this module was written. tests/test_docs.py fails when
docs/configuration.md differs from `render()`.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import math
import pathlib
import sys

DOC_PATH = pathlib.Path(__file__).resolve().parents[2] / "docs" / "configuration.md"
COMMAND = "python -m jaxadmm.app.config_docs --write"

# how each Field.kind reads in the table
KIND_NAMES = {
    "int": "integer",
    "float": "number",
    "bool": "boolean",
    "str": "string",
    "vector": "list of numbers",
    "weight": "number or list of numbers",
    "rows": "list of rows",
}
# the Field attributes rendered in their own columns; any other attribute a Field has (one
# added to the schema later) is listed in the description column with its value
RENDERED = {"kind", "default", "choices", "low", "high", "strict", "optional", "required", "doc"}
RENDERED_WITH_KIND = {"width"}
# one line on what a section is for (sections not listed here get none)
SECTION_NOTES = {
    "problem": "The team: agent model, dimension, number of agents, cable model, time grid.",
    "formation": "Where the agents hang around the load (a circle of `radius` at `height`, "
    "azimuths 2πi/b + `azimuth_offset`) and where the load starts and ends.",
    "load": "The point-mass load: mass, cost weights, body radius.",
    "agent": "The agents (one model for all): masses, cost weights, quadrotor parameters.",
    "solver": "ADMM, the joint AL-iLQR and the rounds variant: schedules, caps, tolerances, "
    "initial guess, presolve.",
    "limits": "Local constraints of every body (h ≤ 0); an absent key means no such constraint.",
    "obstacles": "Cylinder obstacles, kept clear by every body's radius times "
    "`inflation_scale` plus `inflation_margin`.",
    "waypoint": "A cost ½·weight·‖r − r̂‖² on every body's position at one knot (RAL20's fan).",
    "batch": "`jaxadmm batch`: uniform ranges [low, high] of the sampled formation "
    "parameters (an absent range keeps the config's own value for every problem) and the "
    "batch scheduler.",
}


def _config_module():
    return importlib.import_module("jaxadmm.app.config")


def _number(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    v = float(v)
    if not math.isfinite(v):
        return {math.inf: "inf", -math.inf: "-inf"}.get(v, "nan")
    if v == int(v) and abs(v) < 1e6:
        return f"{v:.1f}"
    short = f"{v:g}"
    return short if float(short) == v else repr(v)


def _bound(v) -> str:
    if isinstance(v, float) and math.isfinite(v) and v == int(v) and abs(v) < 1e15:
        return str(int(v))
    return _number(v)


def toml_value(v) -> str:
    """A default as it would be written in a TOML file."""
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"
    if isinstance(v, (bool, int, float)):
        return _number(v)
    return str(v)


def _cell(text: str) -> str:
    """Text safe inside a markdown table cell."""
    return " ".join(str(text).split()).replace("|", "\\|")


def type_name(field) -> str:
    kind = getattr(field, "kind", "")
    name = KIND_NAMES.get(kind, kind)
    if kind == "rows" and getattr(field, "width", 0):
        name = f"list of rows of {field.width} numbers"
    return name


def allowed(field) -> str:
    """Choices and bounds (for lists: of every entry)."""
    parts = []
    choices = getattr(field, "choices", ())
    if choices:
        parts.append("one of " + ", ".join(f"`{toml_value(c)}`" for c in choices))
    low, high = getattr(field, "low", None), getattr(field, "high", None)
    bounds = []
    if low is not None:
        bounds.append(("> " if getattr(field, "strict", False) else "≥ ") + _bound(low))
    if high is not None:
        bounds.append("≤ " + _bound(high))
    if bounds:
        each = "each entry " if getattr(field, "kind", "") in ("vector", "rows") else ""
        if getattr(field, "kind", "") == "weight":
            each = "each value "
        parts.append(each + ", ".join(bounds))
    return "; ".join(parts)


def default_text(field) -> str:
    if getattr(field, "required", False):
        return "required" + (
            f" (e.g. `{toml_value(field.default)}`)" if field.default is not None else ""
        )
    if field.default is None:
        return "absent"
    return f"`{toml_value(field.default)}`"


def description(field) -> str:
    text = getattr(field, "doc", "") or ""
    extra = []
    if dataclasses.is_dataclass(field):
        for f in dataclasses.fields(field):
            if f.name in RENDERED or f.name in RENDERED_WITH_KIND:
                continue
            value = getattr(field, f.name)
            if value == f.default:
                continue
            extra.append(f"{f.name}: {toml_value(value)}")
    if extra:
        text = (text + " " if text else "") + "(" + "; ".join(extra) + ")"
    return text


def render() -> str:
    """The markdown page: every section and key of the schema, as it is now."""
    cfg = _config_module()
    schema = cfg.SCHEMA
    lines = [
        "# Configuration reference",
        "",
        "<!-- Generated from jaxadmm.app.config.SCHEMA by `python -m jaxadmm.app.config_docs`;",
        f"     do not edit by hand. Regenerate with `{COMMAND}`. -->",
        "",
        "A config is a TOML file of sections (`[problem]`, `[solver]`, ...) of `key = value`",
        "lines. Every key below is checked before anything is compiled; a bad one is one",
        "`ConfigError` line, `FILE: section.key: reason` (the CLI exits with code 2). On the",
        "command line `--set section.key=value` overrides one key (the value in TOML syntax;",
        "a bare word is a string), e.g. `--set solver.max_outer_iterations=50`.",
        "",
        "Columns: *type* is what the TOML value must be (a *number* may be written as an",
        "integer; a *number or list of numbers* is a scalar, meaning that value times the",
        "identity, or the diagonal); *default* is the value used when the key is absent",
        "(*absent*: no default, the feature is off or the value is derived, see the",
        "description; *required*: every config file must give it); *allowed* lists the",
        "accepted strings and the bounds (`>` exclusive, `≥` inclusive).",
        "",
    ]
    doc = inspect.getdoc(getattr(cfg, "load_config", None))
    if doc:
        lines += ["`jaxadmm.load_config`:", "", "```text", *doc.splitlines(), "```", ""]
    lines += ["Sections: " + ", ".join(f"[`[{s}]`](#{s})" for s in schema) + ".", ""]
    for section, fields in schema.items():
        lines += [
            f"## {section}",
            "",
            f"`[{section}]`, {len(fields)} keys. {SECTION_NOTES.get(section, '')}".rstrip(),
            "",
            "| key | type | default | allowed | description |",
            "|---|---|---|---|---|",
        ]
        for key, field in fields.items():
            row = (
                f"`{key}`",
                type_name(field),
                default_text(field),
                allowed(field),
                description(field),
            )
            lines.append("| " + " | ".join(_cell(c) for c in row) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m jaxadmm.app.config_docs",
        description="Print the configuration reference (markdown) generated from the schema.",
    )
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", action="store_true", help=f"write it to {DOC_PATH}")
    group.add_argument(
        "--check", action="store_true", help="exit 1 when the file differs from the schema"
    )
    args = parser.parse_args(argv)
    text = render()
    if args.write:
        DOC_PATH.write_text(text, encoding="utf-8")
        print(f"wrote {DOC_PATH}", file=sys.stderr)
        return 0
    if args.check:
        current = DOC_PATH.read_text(encoding="utf-8") if DOC_PATH.exists() else None
        if current != text:
            print(f"{DOC_PATH} is out of date; run `{COMMAND}`", file=sys.stderr)
            return 1
        return 0
    sys.stdout.buffer.write(text.encode("utf-8"))
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
