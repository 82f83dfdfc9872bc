"""Offline export: one self-contained HTML file that plays a run (or a batch grid) without a server."""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

import numpy as np
import viser

from .data import load_runs
from .scene import GridScene, RunScene, frame_camera, scene_bounds, time_index_of


def _quiet_server() -> viser.ViserServer:
    with contextlib.redirect_stdout(io.StringIO()):
        return viser.ViserServer(host="127.0.0.1", port=0, verbose=False)


def record_html(
    server: viser.ViserServer, runs: list, fps: float = 20.0, problem: int | None = None
) -> str:
    """Build the scene on ``server`` and record one pass through the horizon at ``fps``; returns the HTML.

    A single problem (``problem`` index, or the only run) is shown as a run scene, several as a grid.
    """
    if problem is not None or len(runs) == 1:
        run = runs[problem or 0]
        scene = RunScene(server, run)
        frame_camera(server, *scene_bounds([run]), panel_shift=0.0)
        t0, t1 = float(run.t[0]), float(run.t[-1])

        def pose(t: float) -> None:
            scene.show(time_index_of(run, t))
    else:
        grid = GridScene(server, runs)
        frame_camera(server, grid.lo, grid.hi, panel_shift=0.0)
        t0, t1 = min(float(r.t[0]) for r in runs), max(float(r.t[-1]) for r in runs)
        pose = grid.show
    pose(t0)
    recorder = server.get_scene_serializer()
    frames = max(int(np.ceil((t1 - t0) * fps)), 1)
    for t in np.linspace(t0, t1, frames + 1):
        pose(float(t))
        recorder.insert_sleep(1.0 / fps)
    return recorder.as_html()


def export_html(
    run_dir: str | Path, out_file: str | Path, fps: float = 20.0, problem: int | None = None
) -> Path:
    """Write ``out_file``: the client and the recorded playback in one HTML file (written atomically)."""
    runs = load_runs(run_dir)
    out = Path(out_file)
    server = _quiet_server()
    try:
        html = record_html(server, runs, fps=fps, problem=problem)
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(html, encoding="utf-8")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out
