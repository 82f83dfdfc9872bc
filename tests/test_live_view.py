"""`jaxadmm solve --view`: the compiled ADMM loop feeds the live viewer after every outer
iteration through the progress callback; a solve without it has no host callback at all."""

import threading

import numpy as np
from conftest import r19

import jaxadmm
from jaxadmm.app import build
from jaxadmm.app import solve as solver
from jaxadmm.team import admm
from jaxadmm.viewer import LiveView

SMALL = ["problem.knots=5", "solver.max_outer_iterations=4"]


def test_progress_hook_feeds_the_live_view_every_outer_iteration():
    config = r19("r19_3di_3d", SMALL)
    before = set(threading.enumerate())
    live = LiveView(port=0, dt=config.dt)
    seen = []

    def hook(i, violation, dual, cost, penalty, XL, XA):
        seen.append((int(i), np.array(XL), np.array(XA)))
        live.update(int(i), XL, XA, float(violation), float(cost))

    sol = jaxadmm.solve(config, "admm", progress=hook)
    assert [i for i, _, _ in seen] == list(range(sol.outer_iterations))
    # the last update is the returned trajectory
    np.testing.assert_allclose(seen[-1][1], sol.load_states)
    np.testing.assert_allclose(seen[-1][2], sol.agent_states)
    assert live.wait_drawn(sol.outer_iterations - 1, timeout=30.0)
    live.close()
    assert set(threading.enumerate()) <= before | {threading.current_thread()}


def test_a_plain_solve_compiles_no_host_callback():
    config = r19("r19_3di_3d", SMALL)
    team, data, guess = build.from_config(config)
    args = (team, data, guess.UL, guess.UA, solver.admm_settings(config))
    plain = admm.solve.lower(*args, **solver.admm_static(config, "admm")).as_text()
    hook = lambda *values: None
    live = admm.solve.lower(*args, **solver.admm_static(config, "admm", progress=hook)).as_text()
    assert "callback" not in plain and "callback" in live
