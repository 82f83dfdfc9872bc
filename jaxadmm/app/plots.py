"""Figures of a solve: trajectories (top xy and side xz views, R19 Figs. 2/4/6) and the
maximum constraint violation per outer iteration on a log axis (R19 Figs. 3/5/7)."""

from __future__ import annotations

import io as _io
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxadmm.app.results import atomic_write_bytes  # noqa: E402


def _save(fig, path):
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(pathlib.Path(path), lambda f: f.write(buf.getvalue()))


def _obstacles(ax, config, view):
    """Cylinders seen end-on in this view (vertical ones from the top, horizontal ones from
    the side): the obstacle filled, its clearance for the agents dashed."""
    if config is None:
        return
    ob = config.obstacles
    key = "vertical" if view == "top" else "horizontal"
    clearance = config.clearance("agent")
    for a, b, r in ob[key] or []:
        ax.add_patch(plt.Circle((a, b), r, color="0.6", alpha=0.6, lw=0))
        ax.add_patch(plt.Circle((a, b), r + clearance, fill=False, ls="--", color="0.5", lw=0.8))
    for name in ("floor", "ceiling"):
        z = config.limits[name]
        if view == "side" and z is not None:
            ax.axhline(z, color="0.4", lw=0.8, ls="-.")


def trajectories_figure(solution, path):
    """Top (x-y) and side (x-z) views of start, goal, obstacles and every body's path."""
    d = solution.load_states.shape[1] // 2
    views = (
        [(0, 1, "x [m]", "y [m]", "top"), (0, 2, "x [m]", "z [m]", "side")]
        if d == 3
        else [(0, 1, "x [m]", "height [m]", "side")]
    )
    fig, axes = plt.subplots(
        len(views), 1, figsize=(7, 3.4 * len(views)), squeeze=False, constrained_layout=True
    )
    colors = plt.cm.tab10.colors
    for ax, (i, j, xl, yl, title) in zip(axes[:, 0], views):
        L = solution.load_states
        ax.plot(L[:, i], L[:, j], "k-o", ms=3, label="load")
        for a, X in enumerate(solution.agent_states):
            ax.plot(X[:, i], X[:, j], "-", color=colors[a % 10], label=f"agent {a + 1}")
            for k in (0, -1):
                ax.plot([X[k, i], L[k, i]], [X[k, j], L[k, j]], ":", color=colors[a % 10])
        if d == 3:
            _obstacles(ax, getattr(solution, "config", None), title)
        ax.plot(L[0, i], L[0, j], "gs", ms=8, label="start")
        ax.plot(L[-1, i], L[-1, j], "r*", ms=11, label="end")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(f"{title} view ({solution.method}, {solution.status})")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=3, loc="best")
    _save(fig, path)


def violation_figure(solutions, path, title="max constraint violation"):
    """max |c| per outer iteration, log scale, one curve per solution."""
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for s in solutions:
        v = np.asarray(s.history["max_violation"])
        ax.semilogy(np.arange(1, v.size + 1), v, "-o", ms=3, label=f"{s.method} ({s.status})")
    ax.set_xlabel("outer iteration")
    ax.set_ylabel("max |c|")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    _save(fig, path)


def save_figures(solutions, directory):
    """trajectories.png (of the first solution) and violation.png (all of them)."""
    directory = pathlib.Path(directory)
    trajectories_figure(solutions[0], directory / "trajectories.png")
    violation_figure(solutions, directory / "violation.png")
