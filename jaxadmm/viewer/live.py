"""Live view of a running solve: the `progress` callback of `jaxadmm.solve` calls
``LiveView.update`` per outer iteration."""

from __future__ import annotations

import contextlib
import io
import threading
import warnings
from typing import Any

import numpy as np
import viser

from jaxadmm.app.results import QUADROTOR_STATE_WIDTH

from .app import add_convergence_plot, convergence_data, is_loopback
from .data import RunData
from .scene import RunScene, frame_camera, scene_bounds


class LiveView:
    """Draws the latest ADMM iterate on a viser server (its own on ``host:port`` when ``server`` is None).

    ``update`` only copies the arrays and wakes a drawing thread, so the solver never waits on
    the browser; when iterations arrive faster than they are drawn, only the newest is drawn.
    """

    def __init__(
        self,
        server: viser.ViserServer | None = None,
        *,
        summary: dict[str, Any] | None = None,
        dt: float = 1.0,
        host: str = "127.0.0.1",
        port: int = 0,
    ) -> None:
        self._owns_server = server is None
        if server is None:
            if not is_loopback(host):
                warnings.warn(
                    f"jaxadmm live view listens on {host} (no authentication)", stacklevel=2
                )
            with contextlib.redirect_stdout(io.StringIO()):
                server = viser.ViserServer(
                    host=host, port=port, verbose=False, label="jaxadmm live"
                )
            print(f"jaxadmm live view: http://{host}:{server.get_port()}", flush=True)
        self.server, self.dt = server, float(dt)
        self._summary = summary
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._pending: tuple[int, np.ndarray, np.ndarray] | None = None
        self._history: list[tuple[int, float, float]] = []
        self.drawn_iteration: int | None = None
        self._drawn = threading.Condition()
        self._scene_lock = threading.RLock()
        self.scene: RunScene | None = None
        self._folder = server.gui.add_folder("Live solve")
        with self._folder:
            self.status = server.gui.add_markdown("Waiting for the first outer iteration...")
            self.knot = server.gui.add_slider("Knot", min=0, max=1, step=1, initial_value=0)
        self.plot: Any = None
        self.knot.on_update(lambda _: self._redraw_knot())
        self._thread = threading.Thread(
            target=self._draw_loop, name="jaxadmm-live-view", daemon=True
        )
        self._thread.start()

    def update(
        self, iteration: int, load_states: Any, agent_states: Any, max_violation: float, cost: float
    ) -> None:
        """Record outer iteration ``iteration``: ``load_states (N, 2d)``, ``agent_states (b, N, nx)``."""
        load = np.array(load_states, dtype=np.float64, copy=True)
        agents = np.array(agent_states, dtype=np.float64, copy=True)
        with self._lock:
            self._pending = (int(iteration), load, agents)
            self._history.append((int(iteration), float(max_violation), float(cost)))
        self._wake.set()

    def wait_drawn(self, iteration: int, timeout: float = 10.0) -> bool:
        """Block until ``iteration`` (or a later one) is on screen; False on timeout."""
        with self._drawn:
            return self._drawn.wait_for(
                lambda: self.drawn_iteration is not None and self.drawn_iteration >= iteration,
                timeout,
            )

    def _run_of(self, load: np.ndarray, agents: np.ndarray, history: list) -> RunData:
        n, b = load.shape[0], agents.shape[0]
        d = load.shape[1] // 2
        agent = "quadrotor" if agents.shape[-1] == QUADROTOR_STATE_WIDTH else "double_integrator"
        summary = dict(self._summary or {})
        summary.setdefault("status", "running")
        summary["model"] = {
            "dim": d,
            "agent": agent,
            "num_agents": b,
            **(summary.get("model") or {}),
        }
        hist = np.array([(v, c) for _, v, c in history], dtype=np.float64).reshape(-1, 2)
        return RunData(
            source="live",
            summary=summary,
            t=np.arange(n) * self.dt,
            load_states=load,
            load_controls=np.zeros((n - 1, 0)),
            agent_states=agents,
            agent_controls=np.zeros((b, n - 1, 0)),
            violation_history=hist[:, 0],
            cost_history=hist[:, 1],
        )

    def _draw_loop(self) -> None:
        while True:
            self._wake.wait()
            if self._stop.is_set():
                return
            with self._lock:
                self._wake.clear()
                pending, history = self._pending, list(self._history)
                self._pending = None
            if pending is not None:
                self._draw(*pending, history)

    def _draw(self, iteration: int, load: np.ndarray, agents: np.ndarray, history: list) -> None:
        run = self._run_of(load, agents, history)
        n = run.num_knots
        with self._scene_lock:
            if self.scene is None or self.scene.run.agent_states.shape != agents.shape:
                if self.scene is not None:
                    self.scene.remove()
                self.scene = RunScene(self.server, run, root="/live")
                frame_camera(self.server, *scene_bounds([run]))
                self.knot.max = n - 1
                self.knot.value = n - 1
            self.scene.run = run
            self.scene.show(min(int(self.knot.value), n - 1), force_paths=True)
        data = convergence_data(run.violation_history, run.cost_history, [h[0] for h in history])
        if self.plot is None:
            with self._folder:
                self.plot = add_convergence_plot(self.server.gui, data)
        else:
            self.plot.data = data
        _, viol, cost = history[-1]
        self.status.content = (
            f"**Outer iteration {iteration}**  \nmax violation {viol:.3g}, cost {cost:.6g}"
        )
        with self._drawn:
            self.drawn_iteration = iteration
            self._drawn.notify_all()

    def _redraw_knot(self) -> None:
        with self._scene_lock:
            if self.scene is not None:
                self.scene.show(int(self.knot.value))

    def get_port(self) -> int:
        return self.server.get_port()

    def close(self) -> None:
        """Stop the drawing thread, and the server when this view started it."""
        self._stop.set()
        self._wake.set()
        self._thread.join()
        if self._owns_server:
            with contextlib.redirect_stdout(io.StringIO()):
                self.server.stop()
