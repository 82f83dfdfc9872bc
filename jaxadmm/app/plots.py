"""Figures: of a solve, the trajectories (top xy and side xz views, R19 Figs. 2/4/6) and the
maximum constraint violation per outer iteration on a log axis (R19 Figs. 3/5/7); of a batch,
the success against each sampled parameter that varies, and the distributions of outer
iterations, cost and solve time.

Every figure is rendered to PNG bytes and handed to `write(path, data)`: `results` passes its
atomic writer (`results.write_bytes`); without one the file is written directly. This module
imports no other jaxadmm module.
"""

from __future__ import annotations

import io as _io
import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _write_file(path: pathlib.Path, data: bytes) -> None:
    path.write_bytes(data)


def png_bytes(fig, dpi: int = 110) -> bytes:
    """The figure as PNG bytes (tight bounding box); closes it."""
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _save(fig, path, write=None, dpi: int = 110):
    (write or _write_file)(pathlib.Path(path), png_bytes(fig, dpi))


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


def trajectories_figure(solution, path, write=None):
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
    _save(fig, path, write)


def closed_loop_figure(closed, path, write=None):
    """A closed-loop run: the load's flown path beside the first plan's and the open-loop
    flight's (side view, x-z or x-height), and per replan the solve time, outer iterations
    and the prediction error."""
    d = closed.load_states.shape[1] // 2
    j = d - 1
    fig, axes = plt.subplots(2, 1, figsize=(7, 6.4), constrained_layout=True)
    ax = axes[0]
    first = closed.plans_load[0]
    first = first[np.isfinite(first[:, 0])]
    ax.plot(first[:, 0], first[:, j], "--", color="0.5", label="first plan")
    ax.plot(closed.open_loop_load[:, 0], closed.open_loop_load[:, j], ":", label="open loop")
    ax.plot(closed.load_states[:, 0], closed.load_states[:, j], "k-o", ms=3, label="closed loop")
    goal = closed.goal()
    ax.plot(goal[0], goal[j], "r*", ms=11, label="goal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]" if d == 3 else "height [m]")
    ax.set_title(f"load, side view ({closed.stop}; goal error {closed.goal_error():.3g} m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    ax = axes[1]
    steps = np.arange(len(closed.solve_time))
    ax.semilogy(steps, closed.solve_time, "o-", label="solve time [s]")
    ax.semilogy(steps, np.maximum(closed.prediction_error, 1e-12), "s-", label="prediction [m]")
    ax.set_xlabel("replan")
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot(steps, closed.outer_iterations, "^-", color="C2", label="outer iterations")
    ax2.set_ylabel("outer iterations")
    lines = ax.get_legend_handles_labels()
    lines2 = ax2.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=7, loc="best")
    _save(fig, path, write)


def violation_figure(solutions, path, title="max constraint violation", write=None):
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
    _save(fig, path, write)


def save_figures(solutions, directory, write=None):
    """trajectories.png (of the first solution) and violation.png (all of them)."""
    directory = pathlib.Path(directory)
    trajectories_figure(solutions[0], directory / "trajectories.png", write)
    violation_figure(solutions, directory / "violation.png", write=write)


# --- batches ---------------------------------------------------------------------------------


def varying_parameters(samples: dict) -> list:
    """The scalar sampled parameters that vary over the batch: [(name, (M,) values)]; a
    parameter whose range is one value is left out."""
    out = []
    for key, v in samples.items():
        v = np.asarray(v, float)
        if v.ndim == 1 and v.size and float(np.max(v)) > float(np.min(v)):
            out.append((key, v))
    return out


def batch_success_figure(result, path, write=None):
    """Success (0/1, jittered) against each sampled parameter that varies, with the success
    rate in 8 bins of its range (constant parameters are left out; with none varying, one
    panel with the rate). result: a `batch.BatchResult`."""
    ok = np.array([s.converged for s in result.solutions], float)
    params = varying_parameters(result.samples)
    cols = min(3, max(1, len(params)))
    rows = max(1, -(-len(params) // cols))
    fig, axes = plt.subplots(
        rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False, layout="constrained"
    )
    jitter = np.random.default_rng(0).uniform(-0.05, 0.05, ok.size)
    for ax, (key, v) in zip(axes.ravel(), params):
        ax.plot(v, ok + jitter, ".", ms=4, alpha=0.5, color="tab:gray")
        edges = np.linspace(float(np.min(v)), float(np.max(v)), 9)
        which = np.clip(np.digitize(v, edges) - 1, 0, 7)
        centers, rates = [], []
        for b in range(8):
            m = which == b
            if m.any():
                centers.append(0.5 * (edges[b] + edges[b + 1]))
                rates.append(ok[m].mean())
        ax.plot(centers, rates, "-o", color="tab:blue", ms=4, label="success rate")
        ax.set_ylim(-0.1, 1.1)
        ax.set_xlabel(key)
        ax.grid(alpha=0.3)
    if not params:
        ax = axes[0, 0]
        ax.bar([0], [ok.mean()], color="tab:blue", label="success rate")
        ax.set_xticks([0], ["every problem (no parameter varies)"])
        ax.set_ylim(0, 1.1)
    for ax in axes.ravel()[max(1, len(params)) :]:
        ax.axis("off")
    axes[0, 0].set_ylabel("converged")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"{result.config.name}: {result.num_converged}/{result.num_problems} converged")
    _save(fig, path, write, dpi=100)


def batch_distributions_figure(result, path, write=None):
    """Histograms of the outer iterations, the cost and the solve time per problem, converged
    and not converged problems stacked (non-finite costs left out and counted in the title)."""
    sols = result.solutions
    ok = np.array([s.converged for s in sols])
    panels = [
        ("outer iterations", np.array([s.outer_iterations for s in sols], float)),
        ("cost", np.array([s.cost for s in sols], float)),
        ("solve time per problem (s)", np.array([s.solve_time_s for s in sols], float)),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), layout="constrained")
    for ax, (name, v) in zip(axes, panels):
        finite = np.isfinite(v)
        lo, hi = (float(np.min(v[finite])), float(np.max(v[finite]))) if finite.any() else (0, 1)
        bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 31)
        ax.hist(
            [v[finite & ok], v[finite & ~ok]],
            bins=bins,
            stacked=True,
            label=["converged", "not converged"],
            color=["tab:green", "tab:red"],
        )
        left_out = int((~finite).sum())
        ax.set_title(name + (f" ({left_out} non-finite left out)" if left_out else ""), fontsize=9)
        ax.set_xlabel(name)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("problems")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        f"{result.config.name}: {result.num_problems} problems, scheduler {result.scheduler}"
    )
    _save(fig, path, write, dpi=100)
