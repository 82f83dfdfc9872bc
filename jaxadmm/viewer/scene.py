"""Scene geometry (pure numpy) and the viser scene of one run."""

from __future__ import annotations

import colorsys
import dataclasses

import numpy as np
import viser

from jaxadmm.app.results import QUADROTOR_STATE_WIDTH, QUATERNION

from .data import RunData

TEAM_COLORS = np.array(
    [(230, 20, 20), (20, 60, 235), (10, 170, 40), (245, 130, 0), (190, 0, 200), (0, 180, 200)],
    dtype=np.uint8,
)
LOAD_COLOR = (35, 35, 35)
CABLE_COLOR = (90, 90, 90)
LOAD_PATH_COLOR = (70, 70, 70)
OBSTACLE_COLOR = (150, 150, 160)
DEFAULT_ARM_LENGTH = 0.175
LOAD_RADIUS = 0.2
ROTOR_RADIUS = 0.09
DI_RADIUS = 0.12
IDENTITY_WXYZ = np.array([1.0, 0.0, 0.0, 0.0])


def team_colors(b: int) -> np.ndarray:
    """Distinct saturated colours ``(b, 3) uint8``: a fixed palette, then evenly spaced hues."""
    if b <= len(TEAM_COLORS):
        return TEAM_COLORS[:b].copy()
    hues = np.arange(b) / b
    return np.array(
        [[round(255 * c) for c in colorsys.hsv_to_rgb(h, 1.0, 0.9)] for h in hues], dtype=np.uint8
    )


def lift3(p: np.ndarray) -> np.ndarray:
    """Positions ``(..., d)`` to 3-D ``(..., 3)``; 2-D (x, up) goes to the x-z plane (y = 0)."""
    p = np.asarray(p, dtype=np.float64)
    if p.shape[-1] == 3:
        return p
    return np.stack([p[..., 0], np.zeros_like(p[..., 0]), p[..., 1]], axis=-1)


def quat_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of unit quaternions ``(..., 4)`` (scalar first, body to world)."""
    w, x, y, z = np.moveaxis(np.asarray(wxyz, dtype=np.float64), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def rotor_offsets(arm_length: float = DEFAULT_ARM_LENGTH) -> np.ndarray:
    """Body-frame rotor centres ``(4, 3)`` of the plus layout: rotors 1..4 at +x, +y, -x, -y."""
    a = arm_length
    return np.array([[a, 0, 0], [0, a, 0], [-a, 0, 0], [0, -a, 0]], dtype=np.float64)


def body_to_world(positions: np.ndarray, wxyz: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """World points ``(b, m, 3)`` of body offsets ``(m, 3)`` for poses ``(b, 3)``, ``(b, 4)``."""
    return positions[:, None, :] + np.einsum("bij,mj->bmi", quat_to_matrix(wxyz), offsets)


def _interp(a: np.ndarray, time_index: float, axis: int) -> np.ndarray:
    """Linear interpolation of ``a`` along ``axis`` at a fractional knot index."""
    n = a.shape[axis]
    k = float(np.clip(time_index, 0, n - 1))
    lo = min(int(np.floor(k)), n - 2) if n > 1 else 0
    s = k - lo
    a_lo = np.take(a, lo, axis=axis)
    return a_lo if s == 0.0 else (1 - s) * a_lo + s * np.take(a, lo + 1, axis=axis)


def quad_pose(agent_states: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    """Agent poses at knot ``k`` (fractional: interpolated): positions ``(b, 3)``, wxyz ``(b, 4)``.

    ``agent_states (b, N, nx)``: quadrotor (nx = 13: r, q, v, omega) or double integrator
    (nx = 2d: p, v; identity attitude).
    """
    agent_states = np.asarray(agent_states, dtype=np.float64)
    x = _interp(agent_states, k, axis=1)
    if x.shape[-1] == QUADROTOR_STATE_WIDTH:
        q = x[:, QUATERNION]
        n = agent_states.shape[1]
        k = float(np.clip(k, 0, n - 1))
        if k % 1.0:  # interpolate on the shorter arc: flip q_hi into q_lo's hemisphere
            lo, s = int(k), k % 1.0
            q_lo, q_hi = agent_states[:, lo, QUATERNION], agent_states[:, lo + 1, QUATERNION]
            q_hi = np.where(np.sum(q_lo * q_hi, axis=-1, keepdims=True) < 0, -q_hi, q_hi)
            q = (1 - s) * q_lo + s * q_hi
        q = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
        return x[:, :3].copy(), q
    d = x.shape[-1] // 2
    return lift3(x[:, :d]), np.tile(IDENTITY_WXYZ, (x.shape[0], 1))


def tension_colors(tensions: np.ndarray, t_max: float) -> np.ndarray:
    """Cable colours ``(..., 3) uint8`` from tension magnitudes: gold (slack) to dark red (``t_max``).

    The ramp avoids the saturated team colours."""
    s = np.clip(np.asarray(tensions, dtype=np.float64) / max(t_max, 1e-12), 0.0, 1.0)[..., None]
    low, high = np.array([255.0, 215.0, 0.0]), np.array([120.0, 0.0, 0.0])
    return np.round((1 - s) * low + s * high).astype(np.uint8)


def trajectories(run: RunData, iterate: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Load and agent states ``(N, 2d)``, ``(b, N, nx)`` of the final result or of iterate ``iterate`` (0-based)."""
    if iterate is None:
        return run.load_states, run.agent_states
    if run.num_iterates == 0:
        raise ValueError(f"{run.source}: no iterates stored")
    j = int(np.clip(iterate, 0, run.num_iterates - 1))
    return run.iterate_load_states[j], run.iterate_agent_states[j]


@dataclasses.dataclass(frozen=True)
class SceneState:
    """Everything drawn at one instant: ``load_position (3,)``, ``agent_positions (b, 3)``,
    ``agent_wxyz (b, 4)``, ``cable_points (b, 2, 3)`` (agent end, load end), ``cable_colors (b, 3)``,
    ``tensions (b,)`` or None, ``load_path (N, 3)``, ``agent_paths (b, N, 3)``."""

    load_position: np.ndarray
    agent_positions: np.ndarray
    agent_wxyz: np.ndarray
    cable_points: np.ndarray
    cable_colors: np.ndarray
    tensions: np.ndarray | None
    load_path: np.ndarray
    agent_paths: np.ndarray


def paths(load_states: np.ndarray, agent_states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World paths: load ``(N, 3)`` and agents ``(b, N, 3)``."""
    d = load_states.shape[-1] // 2
    nx = agent_states.shape[-1]
    return lift3(load_states[:, :d]), lift3(
        agent_states[..., : 3 if nx == QUADROTOR_STATE_WIDTH else nx // 2]
    )


def scene_state_at(run: RunData, time_index: float, iterate: int | None = None) -> SceneState:
    """The scene at knot ``time_index`` (fractional: interpolated) of the result or of an iterate."""
    load_states, agent_states = trajectories(run, iterate)
    load_path, agent_paths = paths(load_states, agent_states)
    load_position = _interp(load_path, time_index, axis=0)
    positions, wxyz = quad_pose(agent_states, time_index)
    cables = np.stack([positions, np.broadcast_to(load_position, positions.shape)], axis=1)
    tensions = None
    colors = np.tile(np.array(CABLE_COLOR, dtype=np.uint8), (run.num_agents, 1))
    if run.tensions is not None:
        k = int(np.clip(np.floor(time_index), 0, run.tensions.shape[1] - 1))
        tensions = run.tensions[:, k]
        colors = tension_colors(tensions, float(np.nanmax(np.abs(run.tensions))))
    return SceneState(
        load_position, positions, wxyz, cables, colors, tensions, load_path, agent_paths
    )


def time_index_of(run: RunData, time_s: float) -> float:
    """Fractional knot index of time ``time_s`` (seconds)."""
    return float(np.interp(time_s, run.t, np.arange(run.num_knots)))


def _box(center: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    corners = np.array(
        [[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=np.float64
    )
    faces = np.array(
        [
            [0, 1, 3],
            [0, 3, 2],
            [4, 6, 7],
            [4, 7, 5],
            [0, 4, 5],
            [0, 5, 1],
            [2, 3, 7],
            [2, 7, 6],
            [0, 2, 6],
            [0, 6, 4],
            [1, 5, 7],
            [1, 7, 3],
        ]
    )
    return center + corners * half, faces


def _disc(
    center: np.ndarray, radius: float, half_height: float, segments: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    ang = 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(segments)], -1)
    top, bot = ring + [0, 0, half_height], ring - [0, 0, half_height]
    verts = np.concatenate([top, bot, [[0, 0, half_height], [0, 0, -half_height]]]) + center
    ct, cb = 2 * segments, 2 * segments + 1
    faces = []
    for i in range(segments):
        j = (i + 1) % segments
        faces += [
            [ct, i, j],
            [cb, segments + j, segments + i],
            [i, segments + i, segments + j],
            [i, segments + j, j],
        ]
    return verts, np.array(faces)


def _merge(parts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, base = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + base)
        base += len(v)
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32)


def quad_mesh(arm_length: float = DEFAULT_ARM_LENGTH) -> tuple[np.ndarray, np.ndarray]:
    """Quadrotor mesh in the body frame: two crossed arms, a hub and 4 rotor discs; ``(V, 3)``, ``(F, 3)``."""
    a, w = arm_length, 0.018
    parts = [
        _box(np.zeros(3), np.array([a, w, w])),
        _box(np.zeros(3), np.array([w, a, w])),
        _box(np.zeros(3), np.array([0.05, 0.05, 0.03])),
    ]
    parts += [_disc(c + [0, 0, 0.03], ROTOR_RADIUS, 0.006) for c in rotor_offsets(a)]
    return _merge(parts)


def sphere_mesh(radius: float, subdivisions: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Icosphere ``(V, 3)``, ``(F, 3)`` (batched loads, double-integrator agents)."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices, dtype=np.float32), np.asarray(m.faces, dtype=np.uint32)


def agent_mesh(run: RunData) -> tuple[np.ndarray, np.ndarray]:
    """The agents' mesh: a quadrotor, or a small sphere for double integrators."""
    if run.is_quadrotor:
        return quad_mesh(float(run.model.get("arm_length") or DEFAULT_ARM_LENGTH))
    return sphere_mesh(DI_RADIUS)


def scene_bounds(runs: list[RunData]) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box ``lo (3,)``, ``hi (3,)`` around every body of every trajectory and iterate."""
    pts = []
    for run in runs:
        for j in [None] + list(range(run.num_iterates)):
            lp, ap = paths(*trajectories(run, j))
            pts += [lp, ap.reshape(-1, 3)]
    allp = np.concatenate(pts)
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if len(allp) == 0:
        return np.zeros(3), np.ones(3)
    return allp.min(0), allp.max(0)


def frame_camera(
    server: viser.ViserServer, lo: np.ndarray, hi: np.ndarray, panel_shift: float = 0.12
) -> None:
    """Point the initial camera at the box ``lo``..``hi`` from the front-left, above; ``panel_shift``
    (fraction of the box) moves the view right so the scene stays clear of the GUI panel."""
    center = 0.5 * (lo + hi)
    span = max(float(np.max(hi - lo)), float(np.linalg.norm(hi[:2] - lo[:2])), 2.0)
    look_at = center + np.array([panel_shift, 0.0, 0.0]) * span
    server.initial_camera.look_at = look_at
    server.initial_camera.position = look_at + np.array([-0.2, -0.55, 0.3]) * span


class RunScene:
    """Viser nodes of one run under ``root``: quads (mesh under a frame), load, cables, splines,
    obstacles, floor grid and start/goal markers. ``show(time_index, iterate)`` poses them."""

    def __init__(self, server: viser.ViserServer, run: RunData, root: str = "/run") -> None:
        self.server, self.run, self.root = server, run, root
        scn = server.scene
        self.root_frame = scn.add_frame(root, show_axes=False)
        b = run.num_agents
        self.colors = team_colors(b)
        self.arm_length = float(run.model.get("arm_length") or DEFAULT_ARM_LENGTH)
        lo, hi = scene_bounds([run])
        floor = min(0.0, float(lo[2]) - LOAD_RADIUS)
        span = hi - lo
        self.grid = scn.add_grid(
            f"{root}/floor",
            width=float(span[0]) + 6,
            height=float(span[1]) + 6,
            position=(float(lo[0] + hi[0]) / 2, float(lo[1] + hi[1]) / 2, floor),
            cell_size=0.5,
            section_size=1.0,
        )
        state = scene_state_at(run, 0)
        self._add_markers(state)
        self._add_obstacles(lo, hi, floor)
        self.load_path = scn.add_spline_catmull_rom(
            f"{root}/paths/load", points=state.load_path, color=LOAD_PATH_COLOR, thickness=0.03
        )
        self.agent_paths = [
            scn.add_spline_catmull_rom(
                f"{root}/paths/agent{i}",
                points=state.agent_paths[i],
                color=tuple(int(c) for c in self.colors[i]),
                thickness=0.015,
            )
            for i in range(b)
        ]
        self.load = scn.add_icosphere(f"{root}/load", radius=LOAD_RADIUS, color=LOAD_COLOR)
        self.cables = scn.add_line_segments(
            f"{root}/cables",
            points=state.cable_points,
            colors=np.repeat(state.cable_colors[:, None], 2, 1),
            thickness=0.02,
        )
        verts, faces = agent_mesh(run)
        self.agent_frames = []
        for i in range(b):
            self.agent_frames.append(scn.add_frame(f"{root}/agents/{i}", show_axes=False))
            scn.add_mesh_simple(
                f"{root}/agents/{i}/body",
                verts,
                faces,
                color=tuple(int(c) for c in self.colors[i]),
                flat_shading=True,
                side="double",
            )
        self.time_index = 0.0
        self.iterate: int | None = None
        self.show(0.0, force_paths=True)

    def _add_markers(self, state: SceneState) -> None:
        scn, root = self.server.scene, self.root
        start = self.run.summary.get("load_start")
        goal = self.run.summary.get("load_goal")
        start = (
            lift3(np.asarray(start, float)[: self.run.dim])
            if start is not None
            else state.load_path[0]
        )
        goal = (
            lift3(np.asarray(goal, float)[: self.run.dim])
            if goal is not None
            else state.load_path[-1]
        )
        for name, pos, color in (("start", start, (120, 200, 120)), ("goal", goal, (255, 200, 0))):
            scn.add_icosphere(
                f"{root}/markers/{name}",
                radius=LOAD_RADIUS * 1.6,
                color=color,
                opacity=0.35,
                position=pos,
                cast_shadow=False,
                receive_shadow=False,
            )
            scn.add_label(f"{root}/markers/{name}_label", name, position=pos + [0, 0, 0.45])

    def _add_obstacles(self, lo: np.ndarray, hi: np.ndarray, floor: float) -> None:
        scn, root = self.server.scene, self.root
        height = max(float(hi[2]) - floor + 0.6, 2.5)
        length = float(hi[1] - lo[1]) + 6.0
        for i, obs in enumerate(self.run.obstacles):
            if obs["kind"] == "vertical_cylinder":
                pos, wxyz, h = (obs["x"], obs["y"], floor + height / 2), IDENTITY_WXYZ, height
            else:  # horizontal_cylinder, axis along y: rotate the cylinder's z axis onto y
                pos, h = (obs["x"], float(lo[1] + hi[1]) / 2, obs["z"]), length
                wxyz = np.array([np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0])
            scn.add_cylinder(
                f"{root}/obstacles/{i}",
                radius=float(obs["radius"]),
                height=h,
                color=OBSTACLE_COLOR,
                opacity=0.55,
                position=pos,
                wxyz=wxyz,
                cast_shadow=False,
            )

    def set_visible(self, visible: bool) -> None:
        """Show or hide every node of this run."""
        self.root_frame.visible = visible

    def show(
        self, time_index: float, iterate: int | None = None, force_paths: bool = False
    ) -> SceneState:
        """Pose bodies and cables at knot ``time_index``; redraw the splines when ``iterate`` changes."""
        state = scene_state_at(self.run, time_index, iterate)
        with self.server.atomic():
            for i, frame in enumerate(self.agent_frames):
                frame.position = state.agent_positions[i]
                frame.wxyz = state.agent_wxyz[i]
            self.load.position = state.load_position
            self.cables.points = state.cable_points
            self.cables.colors = np.repeat(state.cable_colors[:, None], 2, 1)
            if force_paths or iterate != self.iterate:
                self.load_path.points = state.load_path
                for i, spline in enumerate(self.agent_paths):
                    spline.points = state.agent_paths[i]
        self.time_index, self.iterate = float(time_index), iterate
        return state

    def remove(self) -> None:
        """Delete every node of this run from the scene."""
        self.root_frame.remove()


class GridScene:
    """Many formations side by side (``runs``, M of them), drawn with one batched mesh for all
    quadrotors (at ``quad_scale`` times their size, for the overview), one for all loads, one
    line-segment node for all cables and a spline per load path."""

    def __init__(
        self,
        server: viser.ViserServer,
        runs: list[RunData],
        root: str = "/grid",
        gap: float = 2.0,
        quad_scale: float = 2.0,
    ) -> None:
        self.server, self.runs = server, runs
        self.root_frame = server.scene.add_frame(root, show_axes=False)
        lo, hi = scene_bounds(runs)
        cell = hi - lo + gap
        cols = max(1, min(len(runs), int(np.ceil(np.sqrt(len(runs) * cell[1] / cell[0])))))
        self.offsets = np.array(
            [[(j % cols) * cell[0], -(j // cols) * cell[1], 0.0] for j in range(len(runs))],
            dtype=np.float64,
        )
        self.lo = lo + np.array([0.0, self.offsets[:, 1].min(), 0.0])
        self.hi = hi + np.array([self.offsets[:, 0].max(), 0.0, 0.0])
        counts = [r.num_agents for r in runs]
        self.agent_offsets = np.repeat(self.offsets, counts, axis=0)
        colors = np.concatenate([team_colors(b) for b in counts])
        scn = server.scene
        span = self.hi - self.lo
        scn.add_grid(
            f"{root}/floor",
            width=float(span[0]) + 6,
            height=float(span[1]) + 6,
            position=(
                float(self.lo[0] + self.hi[0]) / 2,
                float(self.lo[1] + self.hi[1]) / 2,
                min(0.0, float(lo[2]) - LOAD_RADIUS),
            ),
        )
        states = self._states(0.0)
        for j, (run, state) in enumerate(zip(runs, states)):
            scn.add_spline_catmull_rom(
                f"{root}/paths/{j}",
                points=state.load_path + self.offsets[j],
                color=LOAD_PATH_COLOR,
                thickness=0.03,
            )
            scn.add_label(
                f"{root}/labels/{j}",
                f"#{j} {run.summary.get('status', '')}",
                position=state.load_path[0] + self.offsets[j] + [0, 0, -0.5],
            )
        qv, qf = agent_mesh(runs[0])
        pos, wxyz, load_pos, cables = self._pack(states)
        self.quads = scn.add_batched_meshes_simple(
            f"{root}/quads",
            qv,
            qf,
            batched_wxyzs=wxyz,
            batched_positions=pos,
            batched_colors=colors,
            flat_shading=True,
            batched_scales=np.full(len(pos), quad_scale),
            side="double",
        )
        sv, sf = sphere_mesh(LOAD_RADIUS)
        self.loads = scn.add_batched_meshes_simple(
            f"{root}/loads",
            sv,
            sf,
            batched_wxyzs=np.tile(IDENTITY_WXYZ, (len(runs), 1)),
            batched_positions=load_pos,
            batched_colors=LOAD_COLOR,
        )
        self.cables = scn.add_line_segments(
            f"{root}/cables", points=cables, colors=CABLE_COLOR, thickness=0.02
        )

    def _states(self, time_s: float) -> list[SceneState]:
        return [scene_state_at(r, time_index_of(r, time_s)) for r in self.runs]

    def _pack(self, states: list[SceneState]) -> tuple[np.ndarray, ...]:
        pos = np.concatenate([s.agent_positions for s in states]) + self.agent_offsets
        wxyz = np.concatenate([s.agent_wxyz for s in states])
        load_pos = np.stack([s.load_position for s in states]) + self.offsets
        cables = np.concatenate([s.cable_points for s in states]) + self.agent_offsets[:, None, :]
        return pos, wxyz, load_pos, cables

    def show(self, time_s: float) -> None:
        """Pose every formation at time ``time_s`` (seconds; each run clamps to its horizon)."""
        pos, wxyz, load_pos, cables = self._pack(self._states(time_s))
        with self.server.atomic():
            self.quads.batched_positions = pos
            self.quads.batched_wxyzs = wxyz
            self.loads.batched_positions = load_pos
            self.cables.points = cables

    def set_visible(self, visible: bool) -> None:
        self.root_frame.visible = visible

    def remove(self) -> None:
        self.root_frame.remove()
