"""Test set-up: float64, CPU, quiet compilation cache; shared solved problems.

Required tests (CI honesty)
---------------------------
Some tests need things pip alone does not give: the real-browser viewer tests (marker
``browser``: Debian's /usr/bin/chromium + playwright) and the CasADi + Ipopt comparisons
(marker ``ipopt``: the ``casadi`` wheel).  Locally they skip when those are missing.  Under
``JAXADMM_REQUIRE_ALL=1`` (set by ``.ci/run``) such a skip is turned into a failure: a test
skipped while it carries one of the markers in ``REQUIRED_MARKERS``, or whose skip reason
names one of the missing pieces (casadi, ipopt, chromium, playwright), is reported as failed.
A test is marked ``ipopt`` automatically when its source calls ``importorskip("casadi")``.
``JAXADMM_REQUIRE_MARKERS=browser,ipopt`` (also set by ``.ci/run`` for the full run) further
fails the session unless at least one test of each named marker was collected and passed,
so a deselected, renamed or unmarked test cannot make the check vacuous.
"""

import inspect
import os
import pathlib
import re
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)


def _shared_compilation_cache() -> None:
    """One JAX persistent compilation cache for the test session, shared by the pytest-xdist
    workers: a program whose HLO another test (in any worker) compiled already is loaded, not
    compiled again. It skips XLA's compilation only; tracing, and every result, are unchanged.

    JAXADMM_TEST_XLA_CACHE=DIR keeps the cache in DIR (across sessions too), =off turns it
    off; unset, the first process (the controller) makes a temporary directory, which its
    workers inherit through the environment, and removes it at exit."""
    path = os.environ.get("JAXADMM_TEST_XLA_CACHE", "")
    if path == "off":
        return
    if not path:
        import atexit
        import shutil
        import tempfile

        path = tempfile.mkdtemp(prefix="jaxadmm-test-xla-")
        os.environ["JAXADMM_TEST_XLA_CACHE"] = path  # inherited by the workers
        atexit.register(shutil.rmtree, path, ignore_errors=True)
    from jaxadmm.app.cache import point_compilation_cache

    point_compilation_cache(path)


_shared_compilation_cache()

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
OVERLAYS = CONFIGS / "overlays"


def report_overlay(name: str) -> pathlib.Path:
    """configs/overlays/r19_report_EXP.toml of R19 config NAME (r19_EXP): the report's
    relaxed cable forces and its own ADMM schedule (the R19 configs as published)."""
    return OVERLAYS / f"r19_report_{name.removeprefix('r19_')}.toml"


def r19(name: str, overrides=None, overlays=()):
    """The R19 problem NAME as the report posed and solved it (its relaxation of the cable
    forces, its schedule): configs/NAME.toml with `report_overlay(NAME)`, then `overlays`
    and `overrides`. Tests of solver mechanics on the report's problems use this."""
    import jaxadmm

    return jaxadmm.load_config(
        CONFIGS / f"{name}.toml", overrides, [report_overlay(name), *overlays]
    )


sys.path.insert(0, str(ROOT / "tests"))

REQUIRED_MARKERS = ("browser", "ipopt")
_REQUIRED_REASON = re.compile(r"casadi|ipopt|chromium|chromedriver|playwright", re.IGNORECASE)
_CASADI_SKIP = re.compile(r"""importorskip\(\s*["']casadi["']""")


def _flag(name: str) -> bool:
    return os.environ.get(name, "").strip() not in ("", "0", "false", "no")


def _required_kinds() -> list[str]:
    raw = os.environ.get("JAXADMM_REQUIRE_MARKERS", "")
    return [k.strip() for k in raw.split(",") if k.strip()]


def pytest_collection_modifyitems(config, items):
    for item in items:
        fn = getattr(item, "function", None)
        if fn is None or item.get_closest_marker("ipopt") is not None:
            continue
        try:
            src = inspect.getsource(fn)
        except (OSError, TypeError):
            continue
        if _CASADI_SKIP.search(src):
            item.add_marker(pytest.mark.ipopt)


def _skip_reason(report) -> str:
    lr = report.longrepr
    if isinstance(lr, tuple) and len(lr) == 3:
        return str(lr[2])
    return str(lr)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    report = yield
    if report.skipped and not hasattr(report, "wasxfail") and _flag("JAXADMM_REQUIRE_ALL"):
        reason = _skip_reason(report)
        kinds = [m for m in REQUIRED_MARKERS if item.get_closest_marker(m) is not None]
        if kinds or _REQUIRED_REASON.search(reason):
            report.outcome = "failed"
            report.longrepr = (
                f"JAXADMM_REQUIRE_ALL=1: a required test ({', '.join(kinds) or 'by its reason'}) "
                f"was skipped: {reason}\n"
                "Install what it needs (bash .ci/install_browser.sh for Chromium; "
                "pip install '.[test]' for casadi and playwright), or opt out with "
                "JAXADMM_CI_ALLOW_SKIPS=1 (.ci/run) / unset JAXADMM_REQUIRE_ALL."
            )
    return report


def pytest_runtest_logreport(report):
    # runs where the reports are collected: in the only process, or in the pytest-xdist
    # controller (the workers' reports carry their markers in report.keywords)
    if report.passed and report.when == "call":
        for m in REQUIRED_MARKERS:
            if m in report.keywords:
                _PASSED[m] = _PASSED.get(m, 0) + 1


_PASSED: dict[str, int] = {}
_MISSING: list[str] = []


def pytest_sessionfinish(session, exitstatus):
    kinds = _required_kinds()
    if not kinds or hasattr(session.config, "workerinput"):  # a pytest-xdist worker
        return
    _MISSING[:] = [k for k in kinds if _PASSED.get(k, 0) == 0]
    if _MISSING and session.exitstatus == 0:
        session.exitstatus = 1


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    kinds = _required_kinds()
    if not kinds or hasattr(config, "workerinput"):
        return
    counts = ", ".join(f"{k}: {_PASSED.get(k, 0)} passed" for k in kinds)
    if _MISSING:
        terminalreporter.write_line(
            f"JAXADMM_REQUIRE_MARKERS: no passing test for {', '.join(_MISSING)} ({counts})",
            red=True,
            bold=True,
        )
    else:
        terminalreporter.write_line(f"JAXADMM_REQUIRE_MARKERS: {counts}")
