"""Config validation: every bad input is one ConfigError line naming the file, the field and
the reason, raised before anything is compiled; overlays (partial configs) layered in order.

`BAD_INPUTS` is shared with tests/test_cli.py, which feeds the same table through the CLI.
"""

from __future__ import annotations

import copy
import math
import pathlib
import tomllib

import pytest
from conftest import report_overlay
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxadmm.app import config as C
from jaxadmm.app.config import SCHEMA, Config, ConfigError, from_dict, load_config

ROOT = pathlib.Path(__file__).resolve().parents[1]
DI3 = ROOT / "configs" / "r19_3di_3d.toml"
QUAD = ROOT / "configs" / "r19_3quad.toml"
DI2 = ROOT / "configs" / "r19_2di_2d.toml"


# --- a tiny TOML writer (enough for configs: tables of scalars and flat lists) -------------


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def to_toml(raw: dict) -> str:
    lines = []
    for section, keys in raw.items():
        lines.append(f"[{section}]")
        for k, v in keys.items():
            lines.append(f"{k} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)


def raw_of(path) -> dict:
    return tomllib.loads(pathlib.Path(path).read_text())


# --- the table of bad inputs ---------------------------------------------------------------
# (id, base config, edit(raw) -> raw or a str of TOML text, --set overrides, field, reason)


def _set(section, key, value):
    def edit(raw):
        raw.setdefault(section, {})[key] = value
        return raw

    return edit


def _delete(section, key):
    def edit(raw):
        del raw[section][key]
        return raw

    return edit


def _sets(*edits):
    def edit(raw):
        for e in edits:
            raw = e(raw)
        return raw

    return edit


def _text(text):
    return lambda raw: text


BAD_INPUTS = [
    # structure and types
    ("unknown-section", DI3, _set("bogus", "x", 1), [], "[bogus]", "unknown section"),
    ("unknown-key", DI3, _set("problem", "bogus", 1), [], "problem.bogus", "unknown key"),
    (
        "top-level-key",
        DI3,
        _text('knots = 5\n[problem]\nagent = "quadrotor"\n'),
        [],
        "[knots]",
        "unknown section",
    ),
    (
        "int-as-string",
        DI3,
        _set("problem", "knots", "5"),
        [],
        "problem.knots",
        "must be an integer",
    ),
    ("int-as-float", DI3, _set("problem", "knots", 5.0), [], "problem.knots", "must be an integer"),
    (
        "float-as-string",
        DI3,
        _set("problem", "horizon", "long"),
        [],
        "problem.horizon",
        "must be a number",
    ),
    (
        "bool-as-int",
        DI3,
        _set("problem", "terminal_goal", 1),
        [],
        "problem.terminal_goal",
        "must be true or false",
    ),
    (
        "list-of-strings",
        DI3,
        _set("load", "Q", ["a", "b"]),
        [],
        "load.Q",
        "must be a number or a list of numbers",
    ),
    (
        "empty-list",
        DI3,
        _set("formation", "load_goal", []),
        [],
        "formation.load_goal",
        "must be a list of numbers",
    ),
    (
        "table-as-key",
        DI3,
        _set("problem", "knots", {"a": 1}),
        [],
        "problem.knots",
        "must be an integer",
    ),
    ("section-not-table", DI3, _text('problem = 5\n'), [], "[problem]", "must be a table"),
    (
        "missing-agent",
        DI3,
        _delete("problem", "agent"),
        [],
        "problem.agent",
        "required field missing",
    ),
    (
        "missing-num-agents",
        DI3,
        _delete("problem", "num_agents"),
        [],
        "problem.num_agents",
        "required field missing",
    ),
    ("missing-dim", DI3, _delete("problem", "dim"), [], "problem.dim", "required field missing"),
    # non-positive physical quantities
    ("zero-agent-mass", DI3, _set("agent", "mass", 0.0), [], "agent.mass", "must be > 0"),
    (
        "negative-agent-mass-list",
        DI3,
        _set("agent", "mass", [1.0, -1.0, 1.0]),
        [],
        "agent.mass",
        "must be > 0",
    ),
    ("zero-load-mass", DI3, _set("load", "mass", 0), [], "load.mass", "must be > 0"),
    (
        "zero-inertia",
        QUAD,
        _set("agent", "inertia", [0.0023, 0.0, 0.004]),
        [],
        "agent.inertia",
        "must be > 0",
    ),
    (
        "inertia-length",
        QUAD,
        _set("agent", "inertia", [0.0023, 0.004]),
        [],
        "agent.inertia",
        "must have 3 entries",
    ),
    (
        "negative-cable-length",
        DI3,
        _set("formation", "cable_length", -1.0),
        [],
        "formation.cable_length",
        "must be > 0",
    ),
    ("zero-horizon", DI3, _set("problem", "horizon", 0.0), [], "problem.horizon", "must be > 0"),
    (
        "negative-horizon",
        DI3,
        _set("problem", "horizon", -5.0),
        [],
        "problem.horizon",
        "must be > 0",
    ),
    ("one-knot", DI3, _set("problem", "knots", 1), [], "problem.knots", "must be >= 2"),
    ("zero-knots", DI3, _set("problem", "knots", 0), [], "problem.knots", "must be >= 2"),
    ("huge-knots", DI3, _set("problem", "knots", 10**30), [], "problem.knots", "must be <="),
    (
        "huge-int-as-float",
        DI3,
        _set("load", "mass", 10**400),
        [],
        "load.mass",
        "too large for a float",
    ),
    (
        "zero-penalty",
        DI3,
        _set("solver", "penalty_initial", 0.0),
        [],
        "solver.penalty_initial",
        "must be > 0",
    ),
    ("negative-weight", DI3, _set("agent", "Q", -1.0), [], "agent.Q", "must be >= 0"),
    # non-finite numbers (TOML nan / inf)
    ("nan-weight", DI3, _set("load", "Q", math.nan), [], "load.Q", "must be a finite number"),
    (
        "inf-horizon",
        DI3,
        _set("problem", "horizon", math.inf),
        [],
        "problem.horizon",
        "must be a finite number",
    ),
    (
        "nan-goal",
        DI3,
        _set("formation", "load_goal", [math.nan, 0.0, 0.0]),
        [],
        "formation.load_goal",
        "must be a finite number",
    ),
    (
        "neg-inf-azimuth",
        DI3,
        _set("formation", "azimuth_offset", -math.inf),
        [],
        "formation.azimuth_offset",
        "must be a finite number",
    ),
    (
        "nan-initial-control",
        DI3,
        _set("solver", "initial_control", math.nan),
        [],
        "solver.initial_control",
        "must be a finite number",
    ),
    (
        "nan-in-weight-list",
        DI3,
        _set("agent", "R", [1.0, 1.0, 1.0, math.nan, 1.0, 1.0]),
        [],
        "agent.R",
        "must be a finite number",
    ),
    # counts and names
    (
        "zero-agents",
        DI3,
        _set("problem", "num_agents", 0),
        [],
        "problem.num_agents",
        "must be >= 1",
    ),
    (
        "negative-agents",
        DI3,
        _set("problem", "num_agents", -2),
        [],
        "problem.num_agents",
        "must be >= 1",
    ),
    (
        "unknown-agent",
        DI3,
        _set("problem", "agent", "blimp"),
        [],
        "problem.agent",
        "must be one of quadrotor, double_integrator",
    ),
    (
        "unknown-integrator",
        DI3,
        _set("problem", "integrator", "euler"),
        [],
        "problem.integrator",
        "must be one of",
    ),
    (
        "unknown-cable-model",
        DI3,
        _set("problem", "cable_model", "rope"),
        [],
        "problem.cable_model",
        "must be one of force, tension",
    ),
    (
        "unknown-method",
        DI3,
        _set("solver", "method", "newton"),
        [],
        "solver.method",
        "must be one of admm, admm-parallel, joint",
    ),
    (
        "unknown-guess",
        DI3,
        _set("solver", "initial_guess", "random"),
        [],
        "solver.initial_guess",
        "must be one of",
    ),
    ("bad-dim", DI3, _set("problem", "dim", 4), [], "problem.dim", "must be one of 2, 3"),
    ("quadrotor-2d", QUAD, _set("problem", "dim", 2), [], "problem.dim", "quadrotors fly in 3-D"),
    (
        "attitude-error-point-mass",
        DI3,
        _set("problem", "attitude_error", True),
        [],
        "problem.attitude_error",
        "only quadrotor",
    ),
    (
        "goal-length",
        DI3,
        _set("formation", "load_goal", [10.0, 0.0]),
        [],
        "formation.load_goal",
        "must have 3 entries",
    ),
    (
        "agent-mass-count",
        DI3,
        _set("agent", "mass", [1.0, 1.0]),
        [],
        "agent.mass",
        "must be one number or 3",
    ),
    (
        "cable-length-count",
        DI3,
        _set("formation", "cable_length", [1.63, 1.63]),
        [],
        "formation.cable_length",
        "must be one number or 3",
    ),
    # impossible formations
    (
        "radius-exceeds-cable",
        DI3,
        _set("formation", "cable_length", 0.5),
        [],
        "formation.cable_length",
        "must exceed the formation radius",
    ),
    (
        "radius-equals-cable",
        DI3,
        _sets(_set("formation", "radius", 1.0), _set("formation", "cable_length", 1.0)),
        [],
        "formation.cable_length",
        "must exceed the formation radius",
    ),
    (
        "cable-disagrees",
        DI3,
        _set("formation", "cable_length", 2.0),
        [],
        "formation.cable_length",
        "disagrees with radius",
    ),
    (
        "cable-list-disagrees",
        DI3,
        _set("formation", "cable_length", [1.632993161855452, 1.632993161855452, 1.7]),
        [],
        "formation.cable_length",
        "(agent 2) disagrees",
    ),
    (
        "cable-2d-disagrees",
        DI2,
        _set("formation", "cable_length", 1.2),
        [],
        "formation.cable_length",
        "disagrees",
    ),
    (
        "quadrotors-too-close",
        QUAD,
        _set("formation", "radius", 0.2),
        [],
        "formation.radius",
        "closer than the minimum separation 0.55 m",
    ),
    (
        "many-quadrotors-too-close",
        QUAD,
        _set("problem", "num_agents", 12),
        [],
        "formation.radius",
        "closer than the minimum separation",
    ),
    (
        "min-separation-key",
        DI3,
        _set("formation", "min_separation", 5.0),
        [],
        "formation.radius",
        "closer than the minimum separation 5 m",
    ),
    (
        "negative-min-separation",
        DI3,
        _set("formation", "min_separation", -1.0),
        [],
        "formation.min_separation",
        "must be >= 0",
    ),
    # weights of the wrong length (nx, nu per body)
    (
        "load-Q-length",
        DI3,
        _set("load", "Q", [1.0] * 5),
        [],
        "load.Q",
        "6 entries (the load's state width)",
    ),
    (
        "load-R-length-force",
        DI3,
        _set("load", "R", [1.0] * 3),
        [],
        "load.R",
        "9 entries (the load's control width)",
    ),
    (
        "relaxed-cables-with-taut-rows",
        DI3,
        _sets(_set("problem", "cable_direction", "free"), _set("limits", "taut_cables", True)),
        [],
        "limits.taut_cables",
        'the relaxation problem.cable_direction = "free" has no tensions',
    ),
    (
        "negative-least-tension",
        DI3,
        _set("limits", "tension_min", -1.0),
        [],
        "limits.tension_min",
        "must be >= 0",
    ),
    (
        "load-R-length-tension",
        DI3,
        _sets(_set("problem", "cable_model", "tension"), _set("load", "R", [1.0] * 9)),
        [],
        "load.R",
        "3 entries",
    ),
    ("agent-Qf-length-di", DI3, _set("agent", "Qf", [1.0] * 4), [], "agent.Qf", "6 entries"),
    ("agent-R-length-di", DI3, _set("agent", "R", [1.0] * 4), [], "agent.R", "6 entries"),
    (
        "agent-R-length-di-tension",
        DI3,
        _sets(_set("problem", "cable_model", "tension"), _set("agent", "R", [1.0] * 6)),
        [],
        "agent.R",
        "4 entries",
    ),
    ("agent-Q-length-quad", QUAD, _set("agent", "Q", [1.0] * 12), [], "agent.Q", "13 entries"),
    (
        "agent-Q-length-quad-attitude",
        QUAD,
        _sets(_set("problem", "attitude_error", True), _set("agent", "Q", [1.0] * 13)),
        [],
        "agent.Q",
        "12 entries",
    ),
    ("agent-R-length-quad", QUAD, _set("agent", "R", [1.0] * 4), [], "agent.R", "7 entries"),
    (
        "agent-R-length-quad-tension",
        QUAD,
        _sets(_set("problem", "cable_model", "tension"), _set("agent", "R", [1.0] * 7)),
        [],
        "agent.R",
        "5 entries",
    ),
    # TOML syntax
    ("toml-syntax", DI3, _text("[problem\nagent = 1\n"), [], "TOML syntax error", ""),
    (
        "toml-duplicate-key",
        DI3,
        _text("[problem]\nknots = 5\nknots = 6\n"),
        [],
        "TOML syntax error",
        "",
    ),
    ("toml-bare-string", DI3, _text("[problem]\nagent = quadrotor\n"), [], "TOML syntax error", ""),
    # --set overrides
    (
        "set-bad-syntax",
        DI3,
        None,
        ["problem.knots=[1,"],
        "--set problem.knots=[1,",
        "not valid TOML",
    ),
    (
        "set-bad-number",
        DI3,
        None,
        ["problem.horizon=1e"],
        "--set problem.horizon=1e",
        "not valid TOML",
    ),
    (
        "set-no-equals",
        DI3,
        None,
        ["problem.knots"],
        "--set problem.knots",
        "expected section.key=value",
    ),
    ("set-no-section", DI3, None, ["knots=5"], "--set knots=5", "expected section.key=value"),
    ("set-empty-key", DI3, None, ["problem.=5"], "--set problem.=5", "expected section.key=value"),
    ("set-no-value", DI3, None, ["problem.knots="], "--set problem.knots=", "missing value"),
    ("set-unknown-key", DI3, None, ["solver.bogus=1"], "solver.bogus", "unknown key"),
    ("set-unknown-section", DI3, None, ["bogus.knots=1"], "[bogus]", "unknown section"),
    ("set-wrong-type", DI3, None, ["problem.knots=five"], "problem.knots", "must be an integer"),
    ("set-nan", DI3, None, ["agent.mass=nan"], "agent.mass", "must be a finite number"),
    ("set-zero-mass", DI3, None, ["agent.mass=0"], "agent.mass", "must be > 0"),
]

# file-level errors whose config path does not exist / is not a file (source = the path)
MISSING_FILE = "no_such_config.toml"


def write_case(tmp_path, base, edit) -> pathlib.Path:
    """The config file of a case (a copy of base, edited) in tmp_path."""
    path = tmp_path / f"case_{base.stem}.toml"
    if edit is None:
        path.write_text(base.read_text())
        return path
    out = edit(copy.deepcopy(raw_of(base)))
    path.write_text(out if isinstance(out, str) else to_toml(out))
    return path


def expected_error(path, field, reason) -> tuple[str, str]:
    return f"{path}: {field}", reason


@pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_raises_one_line_config_error(tmp_path, case):
    _, base, edit, overrides, field, reason = case
    path = write_case(tmp_path, base, edit)
    with pytest.raises(ConfigError) as info:
        load_config(path, overrides)
    msg = str(info.value)
    assert isinstance(info.value, ValueError)
    assert "\n" not in msg
    head, why = expected_error(path, field, reason)
    assert msg.startswith(head), msg
    assert why in msg, msg


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ConfigError, match=r"no_such_config\.toml: file not found$"):
        load_config(tmp_path / MISSING_FILE)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path)


def test_non_utf8_file(tmp_path):
    p = tmp_path / "binary.toml"
    p.write_bytes(b"\xff\xfe\x00[problem]")
    with pytest.raises(ConfigError, match="binary.toml: cannot read"):
        load_config(p)


def test_shipped_configs_load():
    for path in (DI3, QUAD, DI2):
        c = load_config(path)
        assert isinstance(c, Config) and c.name == path.stem
    assert load_config().name == C.DEFAULT_CONFIG


def test_overrides_apply_and_bare_words_are_strings():
    c = load_config(
        DI3,
        [
            "problem.knots=5",
            "solver.method=admm-parallel",
            "problem.integrator=rk4",
            "load.Q=[1, 2, 3, 4, 5, 6]",
            "problem.terminal_goal=true",
        ],
    )
    assert c.problem["knots"] == 5 and c.solver["method"] == "admm-parallel"
    assert c.problem["integrator"] == "rk4" and c.load["Q"] == [1.0, 2, 3, 4, 5, 6]
    assert c.problem["terminal_goal"] is True
    c = load_config(DI3, {("problem", "knots"): 7})
    assert c.problem["knots"] == 7
    c = load_config(DI3, "problem.knots=8")
    assert c.problem["knots"] == 8


def test_replace_round_trip():
    c = load_config(DI3)
    assert c.formation["cable_length"] is None
    d = c.replace(solver={"constraint_tolerance": 0.5})
    assert d.solver["constraint_tolerance"] == 0.5
    assert from_dict(c.to_dict(), c.source, c.name) == c
    with pytest.raises(ConfigError, match="agent.mass: must be > 0"):
        c.replace(agent={"mass": 0.0})


def test_explicit_consistent_cable_length_and_min_separation():
    c = load_config(
        DI3, ["formation.cable_length=1.632993161855452", "formation.min_separation=1.0"]
    )
    assert c.formation["cable_length"] == pytest.approx(1.632993161855452)
    # point masses may sit close together (the default minimum separation is 0)
    c = load_config(DI3, ["formation.radius=0.01"])
    assert c.formation["radius"] == 0.01
    # one quadrotor has no neighbour to collide with
    c = load_config(QUAD, ["problem.num_agents=1", "formation.radius=0.0"])
    assert c.problem["num_agents"] == 1


class CompileWatch:
    """Records JAX's compile-pipeline events (tracing, lowering, XLA compilation)."""

    def __init__(self):
        self.events = []

    def _listener(self, event, duration, **kwargs):
        if event.startswith("/jax/core/compile") or "compil" in event:
            self.events.append(event)

    def __enter__(self):
        import jax.monitoring

        jax.monitoring.register_event_duration_secs_listener(self._listener)
        return self

    def __exit__(self, *exc):
        import jax.monitoring

        jax.monitoring.unregister_event_duration_listener(self._listener)
        return False


def test_compile_watch_sees_a_compile():
    import jax
    import jax.numpy as jnp

    with CompileWatch() as w:
        jax.jit(lambda x: x * 3.0 + 1.0)(jnp.arange(3.0))
    assert w.events


def test_validation_is_fast_and_compiles_nothing(tmp_path):
    import time

    paths = [
        write_case(tmp_path / case[0], case[1], case[2])
        for case in BAD_INPUTS
        if (tmp_path / case[0]).mkdir() is None
    ]
    t0 = time.perf_counter()
    with CompileWatch() as w:
        for case, path in zip(BAD_INPUTS, paths):
            with pytest.raises(ConfigError):
                load_config(path, case[3])
    assert w.events == []
    assert (time.perf_counter() - t0) / len(BAD_INPUTS) < 0.05


# --- property-based tests --------------------------------------------------------------------

finite = dict(allow_nan=False, allow_infinity=False)


@st.composite
def valid_raw(draw):
    """A random config that must load: a consistent formation, weights of the right sizes."""
    agent = draw(st.sampled_from(C.AGENTS))
    dim = 3 if agent == "quadrotor" else draw(st.sampled_from((2, 3)))
    b = draw(st.integers(1, 6))
    model = draw(st.sampled_from(C.CABLE_MODELS))
    attitude = agent == "quadrotor" and draw(st.booleans())
    problem = dict(
        agent=agent,
        dim=dim,
        num_agents=b,
        cable_model=model,
        integrator=draw(st.sampled_from(C.INTEGRATORS)),
        horizon=draw(st.floats(0.01, 100, **finite)),
        knots=draw(st.integers(2, 60)),
        attitude_error=attitude,
        terminal_goal=draw(st.booleans()),
        dtype=draw(st.sampled_from(("float64", "float32"))),
    )
    height = draw(st.floats(0.05, 5, **finite))
    if agent == "quadrotor" and b > 1:
        least = C.QUADROTOR_BODY_RADIUS / math.sin(math.pi / b) + 1e-6
        radius = least * draw(st.floats(1.0, 4.0, **finite))
    else:
        radius = draw(st.floats(0.0, 3.0, **finite))
    azimuth = draw(st.floats(-7, 7, **finite)) if dim == 3 else 0.0
    formation = dict(radius=radius, height=height, azimuth_offset=azimuth)
    if dim == 3 and draw(st.booleans()):
        formation["cable_length"] = math.hypot(radius, height)
    formation["load_goal"] = draw(
        st.lists(st.floats(-50, 50, **finite), min_size=dim, max_size=dim)
    )
    sizes = C.body_sizes(problem)

    def weight(n):
        w = st.floats(0, 1e4, **finite)
        return draw(st.one_of(w, st.lists(w, min_size=n, max_size=n)))

    nxL, nuL = sizes["load"]
    nxA, nuA = sizes["agent"]
    neA = nxA - 1 if attitude else nxA
    pos = st.floats(1e-3, 100, **finite)
    load = dict(mass=draw(pos), Q=weight(nxL), R=weight(nuL), Qf=weight(nxL))
    agent_sec = dict(
        mass=draw(st.one_of(pos, st.lists(pos, min_size=b, max_size=b))),
        Q=weight(neA),
        R=weight(nuA),
        Qf=weight(neA),
    )
    if agent == "quadrotor":
        agent_sec["inertia"] = draw(st.lists(pos, min_size=3, max_size=3))
    solver = dict(
        method=draw(st.sampled_from(C.METHODS)),
        max_outer_iterations=draw(st.integers(1, 100)),
        penalty_initial=draw(st.floats(1e-8, 1e8, **finite)),
        initial_guess=draw(st.sampled_from(C.GUESSES)),
        seed=draw(st.integers(0, 2**31)),
    )
    return dict(problem=problem, formation=formation, load=load, agent=agent_sec, solver=solver)


@settings(max_examples=50, deadline=None)
@given(valid_raw())
def test_random_valid_configs_load(raw):
    c = from_dict(copy.deepcopy(raw), "<random>")
    for section, keys in raw.items():
        for key, value in keys.items():
            got = getattr(c, section)[key]
            assert got == (
                float(value)
                if isinstance(value, int) and SCHEMA[section][key].kind == "float"
                else value
            )
    assert c.dt > 0
    assert from_dict(c.to_dict()) == dataclass_replace_source(c)


def dataclass_replace_source(c):
    import dataclasses

    return dataclasses.replace(c, source="<dict>", name="config")


def _mutations(raw):
    """Edits that each make a valid config invalid: (name, function)."""
    p = raw["problem"]
    b = p["num_agents"]
    out = [
        ("unknown section", lambda r: r.update(extra={"x": 1})),
        ("unknown key", lambda r: r["solver"].update(bogus=1)),
        ("missing agent", lambda r: r["problem"].pop("agent")),
        ("agent name", lambda r: r["problem"].update(agent="blimp")),
        ("integrator name", lambda r: r["problem"].update(integrator="rk9")),
        ("cable model name", lambda r: r["problem"].update(cable_model="spring")),
        ("method name", lambda r: r["solver"].update(method="gradient")),
        ("num_agents 0", lambda r: r["problem"].update(num_agents=0)),
        ("knots 1", lambda r: r["problem"].update(knots=1)),
        ("horizon nan", lambda r: r["problem"].update(horizon=math.nan)),
        ("horizon 0", lambda r: r["problem"].update(horizon=0.0)),
        ("horizon str", lambda r: r["problem"].update(horizon="5")),
        ("knots float", lambda r: r["problem"].update(knots=3.0)),
        ("load mass 0", lambda r: r["load"].update(mass=0.0)),
        ("agent mass -1", lambda r: r["agent"].update(mass=-1.0)),
        ("agent mass inf", lambda r: r["agent"].update(mass=math.inf)),
        ("agent mass count", lambda r: r["agent"].update(mass=[1.0] * (b + 1))),
        ("load Q length", lambda r: r["load"].update(Q=[1.0] * (2 * p["dim"] + 1))),
        (
            "agent R length",
            lambda r: r["agent"].update(R=[1.0] * (C.body_sizes(p)["agent"][1] + 1)),
        ),
        ("goal length", lambda r: r["formation"].update(load_goal=[0.0] * (p["dim"] + 1))),
        ("goal nan", lambda r: r["formation"].update(load_goal=[math.nan] * p["dim"])),
        (
            "cable too short",
            lambda r: r["formation"].update(cable_length=r["formation"]["radius"] * 0.5 + 1e-9),
        ),
        ("height 0", lambda r: r["formation"].update(height=0.0)),
        ("weight negative", lambda r: r["agent"].update(Q=-1.0)),
        ("bool as int", lambda r: r["problem"].update(terminal_goal=0)),
        ("section not a table", lambda r: r.update(solver=[1, 2])),
    ]
    if p["dim"] == 3:
        out.append(
            (
                "cable disagrees",
                lambda r: r["formation"].update(
                    cable_length=math.hypot(r["formation"]["radius"], r["formation"]["height"])
                    * 1.1
                ),
            )
        )
    if b > 1:
        out.append(
            (
                "too close",
                lambda r: r["formation"].update(
                    min_separation=1e3, radius=min(r["formation"]["radius"], 10.0)
                ),
            )
        )
    if p["agent"] == "quadrotor":
        out.append(("inertia 0", lambda r: r["agent"].update(inertia=[0.0, 1.0, 1.0])))
        out.append(("quadrotor 2-D", lambda r: r["problem"].update(dim=2)))
    return out


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(valid_raw(), st.data())
def test_random_malformed_configs_raise(raw, data):
    name, mutate = data.draw(st.sampled_from(_mutations(raw)), label="mutation")
    bad = copy.deepcopy(raw)
    mutate(bad)
    with pytest.raises(ConfigError) as info:
        from_dict(bad, "<random>")
    msg = str(info.value)
    assert msg.startswith("<random>: ") and "\n" not in msg, (name, msg)


# arbitrary junk: the loader raises ConfigError or loads, never anything else
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=8), st.binary(max_size=4)
)
junk = st.recursive(
    scalars,
    lambda kids: st.one_of(
        st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=6), kids, max_size=4)
    ),
    max_leaves=12,
)
section_names = st.sampled_from(list(SCHEMA) + ["bogus"])


@st.composite
def junk_raw(draw):
    raw = {}
    for section in draw(st.lists(section_names, max_size=4, unique=True)):
        keys = list(SCHEMA.get(section, {})) + ["bogus"]
        raw[section] = {
            k: draw(junk) for k in draw(st.lists(st.sampled_from(keys), max_size=4, unique=True))
        }
    if draw(st.booleans()):
        raw.setdefault("problem", {}).update(agent="double_integrator", dim=3, num_agents=3)
    return raw


@settings(max_examples=50, deadline=None)
@given(st.one_of(junk_raw(), junk))
def test_loader_never_crashes_on_junk(raw):
    try:
        c = from_dict(raw, "<junk>")
    except ConfigError as e:
        assert str(e).startswith("<junk>: ") and "\n" not in str(e)
    else:
        assert isinstance(c, Config)


@settings(max_examples=50, deadline=None)
@given(st.text(max_size=40))
def test_override_parser_never_crashes(text):
    try:
        section, key, _ = C.parse_override(text)
    except ConfigError as e:
        assert str(e).startswith("--set: --set ") and "\n" not in str(e)
    else:
        assert section and key


def test_builtin_default_is_the_shipped_3quad_config():
    from jaxadmm.app.config import builtin_path

    assert builtin_path().read_text() == (ROOT / "configs" / "r19_3quad.toml").read_text()


# --- overlays ----------------------------------------------------------------------------------

OVERLAYS = ROOT / "configs" / "overlays"
R19_CONFIGS = (DI2, DI3, QUAD)


def _report_sets(*schedule):
    """The --set list of an r19_report_*.toml overlay: the report's relaxation, its own ADMM
    schedule, and the shipped config's schedule undone."""
    relaxed = ["problem.cable_direction=free", "limits.taut_cables=false", "solver.method=admm"]
    undone = [
        "solver.newton_penalty_ratio=1.0",
        "solver.first_knot_penalty_ratio=1.0",
        "solver.distance_penalty_ratio=1.0",
        "solver.goal_penalty_ratio=1.0",
        "solver.penalty_hold_iterations=0",
        "solver.penalty_max=1e8",
        "solver.presolve=false",
        "solver.presolve_cost=load",
        "solver.presolve_agents=rollout",
    ]
    return [*relaxed, *schedule, *undone]


# each shipped overlay: the configs it is meant for (None: the built-in default) and the --set
# list it replaces (as the experiments and jaxadmm.app.batch wrote it)
SHIPPED_OVERLAYS = {
    "r19_tuned.toml": (
        R19_CONFIGS,
        [
            "solver.penalty_initial=1e-2",
            "solver.newton_penalty_ratio=0.03",
            "solver.distance_penalty_ratio=1.0",
            "solver.goal_penalty_ratio=1.0",
            "solver.penalty_hold_iterations=50",
            "solver.penalty_scaling=1.3",
            "solver.penalty_max=100",
            "solver.inner_cost_tolerance=1e-6",
            "solver.presolve=true",
            "solver.presolve_cost=team",
        ],
    ),
    "r19_budget.toml": (
        R19_CONFIGS,
        ["solver.max_outer_iterations=300", "solver.constraint_tolerance=1e-4"],
    ),
    "batch_tuned.toml": (
        (None,) + R19_CONFIGS,
        [
            "solver.penalty_initial=1e-4",
            "solver.penalty_scaling=3",
            "solver.penalty_max=1e4",
            "solver.inner_cost_tolerance=1e-6",
            "solver.constraint_tolerance=1e-4",
            "solver.max_outer_iterations=100",
        ],
    ),
    "ral20_paper_stop.toml": (
        tuple(ROOT / "configs" / f"ral20_{n}.toml" for n in ("doorway", "slot", "p2p")),
        [
            "solver.method=admm",
            "solver.dual_tolerance=1e6",
            "solver.penalty_initial=1.0",
            "solver.newton_penalty_ratio=1.0",
            "solver.first_knot_penalty_ratio=1.0",
            "solver.distance_penalty_ratio=1.0",
            "solver.goal_penalty_ratio=1.0",
            "solver.penalty_hold_iterations=0",
            "solver.penalty_scaling=2.0",
            "solver.penalty_max=100.0",
            "solver.inner_max_iterations=20",
            "solver.inner_first_max_iterations=50",
            "solver.inner_cost_tolerance=1e-5",
            "solver.presolve=true",
            "solver.presolve_cost=load",
            "solver.presolve_agents=rollout",
        ],
    ),
    "batch_caps.toml": (
        (None,) + R19_CONFIGS,
        ["solver.inner_max_iterations=20", "solver.inner_first_max_iterations=50"],
    ),
    "bench_formations.toml": (
        (None, QUAD, DI3),
        [
            "batch.radius=[0.7, 1.2]",
            "batch.height=[1.0, 1.6]",
            "batch.goal_distance=[5, 15]",
            "batch.goal_heading=[0, 6.283185]",
        ],
    ),
    "r19_relaxed.toml": (R19_CONFIGS, ["problem.cable_direction=free"]),
    "r19_report_3quad.toml": (
        (QUAD,),
        _report_sets(
            "solver.max_outer_iterations=30",
            "solver.constraint_tolerance=1e-3",
            "solver.penalty_initial=1e-6",
            "solver.penalty_scaling=1000.0",
            "solver.inner_max_iterations=100",
            "solver.inner_cost_tolerance=1e-2",
            "solver.initial_guess=static",
        ),
    ),
    "r19_report_3di_3d.toml": (
        (DI3,),
        _report_sets(
            "solver.max_outer_iterations=30",
            "solver.constraint_tolerance=1e-4",
            "solver.penalty_initial=1.0",
            "solver.penalty_scaling=2.0",
            "solver.inner_max_iterations=250",
            "solver.inner_cost_tolerance=1e-4",
            "solver.initial_guess=uniform",
            "solver.seed=0",
        ),
    ),
    "r19_report_2di_2d.toml": (
        (DI2,),
        _report_sets(
            "solver.max_outer_iterations=30",
            "solver.constraint_tolerance=1e-4",
            "solver.penalty_initial=1.0",
            "solver.penalty_scaling=2.0",
            "solver.inner_max_iterations=250",
            "solver.inner_cost_tolerance=1e-4",
            "solver.initial_guess=constant",
            "solver.initial_control=5.0",
        ),
    ),
    "batch_perturbed.toml": (
        (None, QUAD, DI3),
        [
            "batch.radius=[0.85, 1.05]",
            "batch.height=[1.2, 1.5]",
            "batch.azimuth_offset=[0.0, 2.0943951]",
            "batch.goal_distance=[8.0, 12.0]",
            "batch.goal_heading=[-0.3, 0.3]",
            "batch.load_mass=[0.8, 1.2]",
            "batch.agent_mass=[0.45, 0.55]",
        ],
    ),
}


def _overlay(tmp_path, name, text) -> pathlib.Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_overlay_applies_and_is_recorded(tmp_path):
    ov = _overlay(tmp_path, "ov.toml", "[solver]\npenalty_initial = 0.5\n[problem]\nknots = 7\n")
    base = load_config(DI3)
    c = load_config(DI3, overlays=[ov])
    assert c.solver["penalty_initial"] == 0.5 and c.problem["knots"] == 7
    assert base.solver["penalty_initial"] != 0.5 and base.problem["knots"] != 7
    assert c.overlays == (str(ov),) and base.overlays == ()
    assert c.source == str(DI3) and c.name == DI3.stem
    # every other field as the config file says
    rest = {s: v for s, v in c.to_dict().items() if s not in ("solver", "problem")}
    assert rest == {s: v for s, v in base.to_dict().items() if s not in ("solver", "problem")}
    # one path on its own, a dict of sections
    assert load_config(DI3, overlays=ov).to_dict() == c.to_dict()
    d = load_config(DI3, overlays=[{"solver": {"penalty_initial": 0.5}, "problem": {"knots": 7}}])
    assert d.to_dict() == c.to_dict() and d.overlays == ("<overlay 1>",)
    # kept through replace and passed on by from_dict
    assert c.replace(solver={"seed": 3}).overlays == c.overlays
    assert from_dict(c.to_dict(), c.source, c.name, c.overlays) == c


def test_overlay_order_later_wins_and_set_wins_over_overlays(tmp_path):
    a = _overlay(tmp_path, "a.toml", "[solver]\npenalty_initial = 0.5\nseed = 1\n")
    b = _overlay(tmp_path, "b.toml", "[solver]\npenalty_initial = 0.25\n")
    c = load_config(DI3, overlays=[a, b])
    assert c.solver["penalty_initial"] == 0.25 and c.solver["seed"] == 1
    assert c.overlays == (str(a), str(b))
    c = load_config(DI3, overlays=[b, a])
    assert c.solver["penalty_initial"] == 0.5
    c = load_config(DI3, ["solver.penalty_initial=2.0"], overlays=[a, b])
    assert c.solver["penalty_initial"] == 2.0 and c.solver["seed"] == 1
    c = load_config(DI3, {("solver", "seed"): 9}, overlays=[a])
    assert c.solver["seed"] == 9
    # a None value of a dict overlay resets the key to its default
    c = load_config(DI3, overlays=[a, {"solver": {"seed": None}}])
    assert c.solver["seed"] == SCHEMA["solver"]["seed"].default


@pytest.mark.parametrize(
    "text, field, reason",
    [
        ("[solver]\nbogus = 1\n", "solver.bogus", "unknown key"),
        ("[bogus]\nx = 1\n", "[bogus]", "unknown section"),
        ("knots = 5\n", "[knots]", "unknown section"),
        ("[solver]\npenalty_initial = 0\n", "solver.penalty_initial", "must be > 0"),
        ('[problem]\nknots = "5"\n', "problem.knots", "must be an integer"),
        ('[solver]\nmethod = "bogus"\n', "solver.method", "must be one of"),
        ("[solver\n", "", "TOML syntax error"),
    ],
)
def test_bad_overlay_raises_one_line_naming_the_overlay(tmp_path, text, field, reason):
    ov = _overlay(tmp_path, "bad_overlay.toml", text)
    with pytest.raises(ConfigError) as info:
        load_config(DI3, overlays=[ov])
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{ov}: {field}"), msg
    assert reason in msg, msg


def test_bad_dict_overlay_and_bad_overlay_type():
    with pytest.raises(ConfigError, match=r"^<overlay 2>: solver\.bogus: unknown key"):
        load_config(DI3, overlays=[{}, {"solver": {"bogus": 1}}])
    with pytest.raises(ConfigError, match="expected a TOML file path or a dict"):
        load_config(DI3, overlays=[3])


def test_missing_overlay_file(tmp_path):
    missing = tmp_path / "no_such_overlay.toml"
    with pytest.raises(ConfigError, match=r"no_such_overlay\.toml: file not found$") as info:
        load_config(DI3, overlays=[missing])
    assert str(info.value).startswith(str(missing))


def test_overlay_consistency_checked_on_the_layered_config(tmp_path):
    """Each field of an overlay is valid alone; the checks between fields run on the result."""
    ov = _overlay(tmp_path, "ov.toml", "[waypoint]\nknot = 99\n")
    with pytest.raises(ConfigError, match="waypoint.knot: 99 exceeds problem.knots"):
        load_config(DI3, overlays=[ov])


def test_every_shipped_overlay_is_listed():
    assert sorted(p.name for p in OVERLAYS.glob("*.toml")) == sorted(SHIPPED_OVERLAYS)


@pytest.mark.parametrize(
    "name, config",
    [(n, c) for n, (configs, _) in SHIPPED_OVERLAYS.items() for c in configs],
    ids=lambda v: v if isinstance(v, str) else getattr(v, "stem", "builtin"),
)
def test_shipped_overlay_equals_its_set_list(name, config):
    sets = SHIPPED_OVERLAYS[name][1]
    # the R19 schedules layer on the report's settings (the shipped configs carry them already)
    pre = [report_overlay(config.stem)] if name in ("r19_tuned.toml", "r19_budget.toml") else []
    c = load_config(config, overlays=[*pre, OVERLAYS / name])
    assert c.to_dict() == load_config(config, sets, overlays=pre).to_dict()
    assert c.overlays == (*map(str, pre), str(OVERLAYS / name))
    assert c.to_dict() != load_config(config, overlays=pre).to_dict()


@pytest.mark.parametrize("config", R19_CONFIGS, ids=lambda p: p.stem)
def test_r19_schedules_layered_as_the_experiments_do(config):
    budget, tuned = (SHIPPED_OVERLAYS[n][1] for n in ("r19_budget.toml", "r19_tuned.toml"))
    report = [report_overlay(config.stem)]
    layered = load_config(
        config, overlays=[*report, OVERLAYS / "r19_budget.toml", OVERLAYS / "r19_tuned.toml"]
    )
    assert layered.to_dict() == load_config(config, budget + tuned, overlays=report).to_dict()
    batch = load_config(
        None, overlays=[OVERLAYS / "batch_tuned.toml", OVERLAYS / "batch_caps.toml"]
    )
    sets = SHIPPED_OVERLAYS["batch_tuned.toml"][1] + SHIPPED_OVERLAYS["batch_caps.toml"][1]
    assert batch.to_dict() == load_config(None, sets).to_dict()


# --- defaults with one source ------------------------------------------------------------------


def test_load_start_and_goal_defaults():
    import numpy as np

    unset = {"formation": {"load_start": None, "load_goal": None}}
    c = load_config(DI3, overlays=[unset])
    assert c.formation["load_start"] is None and c.formation["load_goal"] is None
    np.testing.assert_array_equal(c.load_start(), [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(c.load_goal(), [C.DEFAULT_GOAL_DISTANCE, 0.0, 0.0])
    np.testing.assert_array_equal(c.load_goal(start=[1.0, 2.0, 3.0]), [11.0, 2.0, 3.0])
    c = load_config(DI2, ["formation.load_start=[1, 2]"], overlays=[unset])
    np.testing.assert_array_equal(c.load_start(), [1.0, 2.0])
    np.testing.assert_array_equal(c.load_goal(), [11.0, 2.0])
    c = load_config(DI3, ["formation.load_goal=[1, 2, 3]"])
    np.testing.assert_array_equal(c.load_goal(), [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(c.load_goal(start=[5.0, 5.0, 5.0]), [1.0, 2.0, 3.0])
    assert c.load_goal().dtype == np.float64


@pytest.mark.parametrize(
    "agent, dim, model, load, agent_sizes",
    [
        ("quadrotor", 3, "force", (6, 9), (13, 7)),
        ("quadrotor", 3, "tension", (6, 3), (13, 5)),
        ("double_integrator", 3, "force", (6, 9), (6, 6)),
        ("double_integrator", 2, "force", (4, 6), (4, 4)),
        ("double_integrator", 2, "tension", (4, 3), (4, 3)),
    ],
)
def test_body_sizes_come_from_the_models(agent, dim, model, load, agent_sizes):
    problem = dict(agent=agent, dim=dim, num_agents=3, cable_model=model)
    assert C.body_sizes(problem) == {"load": load, "agent": agent_sizes}
    models = C.body_models(problem)
    assert (models["agent"].nx, models["agent"].nu) == agent_sizes
