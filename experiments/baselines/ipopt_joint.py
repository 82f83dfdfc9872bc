"""CasADi + Ipopt joint solve (direct transcription) of the R19 slung-load experiments.

Independent of ``jaxadmm``: written only from ``shared/reference/benchmark_problems.md``
(sections 1 and 3).  Force-vector cable model, formulation (12) of R19, physically
correct model (gravity on the load, every cable force acts on the load).

Experiments
-----------
A: 2 double integrators + load in 2-D, semi-implicit Euler, N = 11, dt = 0.1,
   cable 1, x_N = x_goal for every body.
B: b double integrators (default 3) + load in 3-D, semi-implicit Euler, N = 11, dt = 0.1.
C: b quadrotors (default 3) + load, RK3 with the quaternion renormalised inside the step,
   N = 15, dt = 5/14.

Transcription
-------------
Decision variables: the states at knots 2..N of every body (knot 1 is the fixed initial
state, passed as a parameter) and all controls at knots 1..N-1.  Constraints: dynamics
x_{k+1} = step(x_k, u_k); Newton's third law f_load,i + f_agent,i = 0 at knots 1..N-1;
||r_i - r_load||^2 - d_i^2 = 0 at knots 2..N (knot 1 is fixed and not a constraint);
in A additionally x_N = x_goal for every body (there the distance rows at N are implied
by x_N = x_goal and are left out, since they would make the Jacobian rank deficient).

Cost (per body, summed): dt * sum_{k=1}^{N-1} [1/2 (x_k-x_f)'Q(x_k-x_f) + 1/2 u_k'R u_k]
+ 1/2 (x_N-x_f)'Q_f(x_N-x_f), scalar x identity weights over the full state and control
(the cable force included, the quaternion Euclidean).  The fixed k = 1 term is included.

Parameters of a built NLP (shape = experiment, b): initial and goal states of every
body, agent masses, load mass, cable lengths.  Build once with :func:`build_nlp` (cached)
and solve many formations with :func:`solve_joint`.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

G = 9.81
INERTIA = (0.0023, 0.0023, 0.004)
ARM = 0.175
KM = 0.0245
RADIUS = 0.9428
HEIGHT = 4.0 / 3.0
CABLE = float(np.sqrt(8.0 / 3.0))
QUAT_MODES = ("raw", "rotation", "normalised")  # see _quad_f


# ----------------------------------------------------------------------------- experiments
@dataclass(frozen=True)
class Experiment:
    name: str
    dim: int
    agent: str  # "double_integrator" | "quadrotor"
    N: int
    dt: float
    integrator: str  # "semi_implicit_euler" | "rk3"
    load_Q: float
    load_R: float
    load_Qf: float
    agent_Q: float
    agent_R: float
    agent_Qf: float
    agent_mass: float
    load_mass: float
    terminal_goal: bool  # x_N = x_goal for every body

    @property
    def nx(self):
        return 13 if self.agent == "quadrotor" else 2 * self.dim

    @property
    def nact(self):  # actuation inputs before the cable force
        return 4 if self.agent == "quadrotor" else self.dim

    @property
    def nu(self):
        return self.nact + self.dim


EXPERIMENTS = {
    "A": Experiment(
        "A",
        2,
        "double_integrator",
        11,
        0.1,
        "semi_implicit_euler",
        1.0,
        0.1,
        1e3,
        1e-3,
        1e-3,
        10.0,
        1.0,
        1.0,
        True,
    ),
    "B": Experiment(
        "B",
        3,
        "double_integrator",
        11,
        0.1,
        "semi_implicit_euler",
        0.01,
        1e-6,
        1e3,
        0.01,
        1e-4,
        1e3,
        1.0,
        1.0,
        False,
    ),
    "C": Experiment(
        "C",
        3,
        "quadrotor",
        15,
        5.0 / 14.0,
        "rk3",
        0.01,
        1e-5,
        1e4,
        0.01,
        1e-4,
        1e3,
        0.5,
        1.0,
        False,
    ),
}


# ----------------------------------------------------------------------------- dynamics
def _gravity(dim):
    g = [0.0] * dim
    g[-1] = -G
    return ca.DM(g)


def _quat_mult(p, q):
    pw, pv = p[0], p[1:4]
    qw, qv = q[0], q[1:4]
    return ca.vertcat(pw * qw - ca.dot(pv, qv), pw * qv + qw * pv + ca.cross(pv, qv))


def _quat_rot(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def _quad_f(x, u, m, quat_mode="rotation"):
    """x (13), u = [4 rotors, 3 cable force on the agent].

    quat_mode (matters only at the intermediate RK stages, where |q| != 1):
      "raw": R(q) and q̇ = ½ q ⊗ [0; ω] with the stage's q as it is;
      "rotation": R(q/|q|), q̇ with the raw q;
      "normalised": q/|q| in both R and q̇.
    """
    J = ca.DM(INERTIA)
    q, v, w = x[3:7], x[7:10], x[10:13]
    if quat_mode == "normalised":
        q = q / ca.norm_2(q)
    qr = q / ca.norm_2(q) if quat_mode == "rotation" else q
    rot, f_c = u[0:4], u[4:7]
    F = ca.vertcat(0, 0, rot[0] + rot[1] + rot[2] + rot[3])
    tau = ca.vertcat(
        ARM * (rot[1] - rot[3]), ARM * (rot[2] - rot[0]), KM * (rot[0] - rot[1] + rot[2] - rot[3])
    )
    qdot = 0.5 * _quat_mult(q, ca.vertcat(0, w))
    vdot = _gravity(3) + (ca.mtimes(_quat_rot(qr), F) + f_c) / m
    wdot = (tau - ca.cross(w, J * w)) / J
    return ca.vertcat(v, qdot, vdot, wdot)


def _pm_f(x, a_force, m, dim):
    """Point mass [p; v], total non-gravity force a_force."""
    return ca.vertcat(x[dim:], _gravity(dim) + a_force / m)


def _rk3(f, x, dt):
    k1 = dt * f(x)
    k2 = dt * f(x + k1 / 2)
    k3 = dt * f(x - k1 + 2 * k2)
    return x + (k1 + 4 * k2 + k3) / 6


def _sie(f, x, dt, dim):
    """Semi-implicit Euler for a point mass: v+ = v + dt a; p+ = p + dt v+."""
    a = f(x)[dim:]
    v_new = x[dim:] + dt * a
    return ca.vertcat(x[:dim] + dt * v_new, v_new)


def _step_agent(ex: Experiment, x, u, m, quat_mode="rotation"):
    if ex.agent == "quadrotor":
        assert ex.integrator == "rk3"
        xn = _rk3(lambda z: _quad_f(z, u, m, quat_mode), x, ex.dt)
        qn = xn[3:7] / ca.norm_2(xn[3:7])
        return ca.vertcat(xn[0:3], qn, xn[7:13])
    d = ex.dim
    f = lambda z: _pm_f(z, u[:d] + u[d : 2 * d], m, d)
    if ex.integrator == "semi_implicit_euler":
        return _sie(f, x, ex.dt, d)
    return _rk3(f, x, ex.dt)


def _step_load(ex: Experiment, x, f_total, m):
    d = ex.dim
    f = lambda z: _pm_f(z, f_total, m, d)
    if ex.integrator == "semi_implicit_euler":
        return _sie(f, x, ex.dt, d)
    return _rk3(f, x, ex.dt)


# ----------------------------------------------------------------------------- NLP build
@dataclass
class JointNLP:
    ex: Experiment
    b: int
    solver: ca.Function
    lbg: np.ndarray
    ubg: np.ndarray
    nw: int
    np_: int
    # slices into w
    xl_idx: np.ndarray  # (N-1, 2d)   load states, knots 2..N
    ul_idx: np.ndarray  # (N-1, b*d)  load controls
    xa_idx: np.ndarray  # (b, N-1, nx)
    ua_idx: np.ndarray  # (b, N-1, nu)
    build_time_s: float
    cost_fn: ca.Function = field(repr=False)
    g_fn: ca.Function = field(repr=False)
    quat_mode: str = "rotation"
    # cable_direction "along": each load force is γ (r_i − r_L)/ℓ_i with γ ≥ 0, (b, N-1)
    gamma_idx: np.ndarray | None = None

    def pack_params(self, xl0, xa0, xlg, xag, m_agent, m_load, cable):
        return np.concatenate(
            [
                np.ravel(xl0),
                np.ravel(xa0),
                np.ravel(xlg),
                np.ravel(xag),
                np.ravel(m_agent),
                [float(m_load)],
                np.ravel(cable),
            ]
        ).astype(float)

    def pack_w(self, XL, UL, XA, UA):
        """XL (N, 2d) (knot 1 ignored), UL (N-1, b d), XA (b, N, nx), UA (b, N-1, nu)."""
        w = np.zeros(self.nw)
        w[self.xl_idx] = np.asarray(XL)[1:]
        w[self.ul_idx] = UL
        w[self.xa_idx] = np.asarray(XA)[:, 1:]
        w[self.ua_idx] = UA
        if self.gamma_idx is not None:  # the pull along each cable: f·e
            d = self.ex.dim
            n = np.asarray(UL).shape[0]
            f = np.asarray(UL).reshape(n, self.b, d).transpose(1, 0, 2)
            e = np.asarray(XA)[:, :n, :d] - np.asarray(XL)[None, :n, :d]
            e = e / np.linalg.norm(e, axis=-1, keepdims=True)
            w[self.gamma_idx] = np.maximum(np.sum(f * e, axis=-1), 0.0)
        return w

    def unpack_w(self, w, xl0, xa0):
        w = np.asarray(w).ravel()
        XL = np.vstack([np.ravel(xl0)[None], w[self.xl_idx]])
        XA = np.concatenate([np.asarray(xa0).reshape(self.b, 1, -1), w[self.xa_idx]], axis=1)
        return XL, w[self.ul_idx], XA, w[self.ua_idx]


_SOLVER_OPTS_DEFAULT = dict(tol=1e-8, max_iter=3000)


_NLP_CACHE: dict = {}


CABLE_DIRECTIONS = ("free", "along")


def _cache_key(experiment, b, print_level, ipopt_options, quat_mode, cable_direction="free"):
    opts = dict(_SOLVER_OPTS_DEFAULT)
    opts.update(ipopt_options or {})
    return (
        experiment,
        int(b),
        int(print_level),
        tuple(sorted(opts.items())),
        quat_mode,
        cable_direction,
    )


def build_nlp(
    experiment="C",
    b=3,
    print_level=0,
    ipopt_options=None,
    quat_mode="rotation",
    cable_direction="free",
) -> JointNLP:
    """Build (or fetch from the cache) the NLP of one shape.

    The cache key is (experiment, b, print_level, Ipopt options, quat_mode,
    cable_direction); everything that differs between formations (initial and goal states,
    masses, cable lengths) is a CasADi parameter, so one build serves any number of solves.
    cable_direction "free": R19's free cable-force vectors; "along": each force on the load
    is γ (r_i − r_L)/ℓ_i with a variable γ ≥ 0 (the cable pulls along itself), written
    independently of jaxadmm's direction rows.
    """
    if quat_mode not in QUAT_MODES:
        raise ValueError(f"quat_mode must be one of {QUAT_MODES}")
    if cable_direction not in CABLE_DIRECTIONS:
        raise ValueError(f"cable_direction must be one of {CABLE_DIRECTIONS}")
    key = _cache_key(experiment, b, print_level, ipopt_options, quat_mode, cable_direction)
    if key not in _NLP_CACHE:
        _NLP_CACHE[key] = _build(
            EXPERIMENTS[experiment],
            int(b),
            int(print_level),
            dict(key[3]),
            quat_mode,
            cable_direction,
        )
    return _NLP_CACHE[key]


def _build(
    ex: Experiment,
    b: int,
    print_level: int,
    ipopt_options: dict,
    quat_mode: str = "rotation",
    cable_direction: str = "free",
) -> JointNLP:
    t0 = time.perf_counter()
    if ex.name == "A" and b != 2:
        raise ValueError("experiment A has exactly 2 agents")
    N, d, nx, nu = ex.N, ex.dim, ex.nx, ex.nu
    nxl = 2 * d
    # decision variables, laid out knot by knot (load then agents) for a banded KKT
    counter = [0]

    def take(*shape):
        n = int(np.prod(shape))
        idx = np.arange(counter[0], counter[0] + n).reshape(shape)
        counter[0] += n
        return idx

    xl_idx = np.zeros((N - 1, nxl), int)
    ul_idx = np.zeros((N - 1, b * d), int)
    xa_idx = np.zeros((b, N - 1, nx), int)
    ua_idx = np.zeros((b, N - 1, nu), int)
    for k in range(N - 1):
        ul_idx[k] = take(b * d)
        for i in range(b):
            ua_idx[i, k] = take(nu)
        xl_idx[k] = take(nxl)
        for i in range(b):
            xa_idx[i, k] = take(nx)
    gamma_idx = take(b, N - 1) if cable_direction == "along" else None
    nw = counter[0]
    w = ca.SX.sym("w", nw)

    # parameters
    pcount = [0]

    def ptake(n):
        sl = slice(pcount[0], pcount[0] + n)
        pcount[0] += n
        return sl

    s_xl0, s_xa0 = ptake(nxl), ptake(b * nx)
    s_xlg, s_xag = ptake(nxl), ptake(b * nx)
    s_ma, s_ml, s_d = ptake(b), ptake(1), ptake(b)
    p = ca.SX.sym("p", pcount[0])
    xl0, xlg = p[s_xl0], p[s_xlg]
    xa0 = [p[s_xa0][i * nx : (i + 1) * nx] for i in range(b)]
    xag = [p[s_xag][i * nx : (i + 1) * nx] for i in range(b)]
    m_a = p[s_ma]
    m_l = p[s_ml]
    dc = p[s_d]

    def W(idx):
        return w[[int(j) for j in np.ravel(idx)]]

    XL = [xl0] + [W(xl_idx[k]) for k in range(N - 1)]
    UL = [W(ul_idx[k]) for k in range(N - 1)]
    XA = [[xa0[i]] + [W(xa_idx[i, k]) for k in range(N - 1)] for i in range(b)]
    UA = [[W(ua_idx[i, k]) for k in range(N - 1)] for i in range(b)]

    # cost
    J = 0
    for k in range(N - 1):
        e = XL[k] - xlg
        J += ex.dt * (0.5 * ex.load_Q * ca.sumsqr(e) + 0.5 * ex.load_R * ca.sumsqr(UL[k]))
        for i in range(b):
            e = XA[i][k] - xag[i]
            J += ex.dt * (0.5 * ex.agent_Q * ca.sumsqr(e) + 0.5 * ex.agent_R * ca.sumsqr(UA[i][k]))
    J += 0.5 * ex.load_Qf * ca.sumsqr(XL[N - 1] - xlg)
    for i in range(b):
        J += 0.5 * ex.agent_Qf * ca.sumsqr(XA[i][N - 1] - xag[i])

    # constraints, knot by knot
    g = []
    for k in range(N - 1):
        f_tot = 0
        for i in range(b):
            f_tot = f_tot + UL[k][i * d : (i + 1) * d]
        g.append(XL[k + 1] - _step_load(ex, XL[k], f_tot, m_l))
        for i in range(b):
            g.append(XA[i][k + 1] - _step_agent(ex, XA[i][k], UA[i][k], m_a[i], quat_mode))
        for i in range(b):
            g.append(UL[k][i * d : (i + 1) * d] + UA[i][k][ex.nact : ex.nact + d])
        if gamma_idx is not None:  # along each cable: f_L,i = γ (r_i − r_L)/ℓ_i
            for i in range(b):
                along = W(gamma_idx[i, k]) * (XA[i][k][:d] - XL[k][:d]) / dc[i]
                g.append(UL[k][i * d : (i + 1) * d] - along)
        kk = k + 1  # distance at knots 2..N
        if not (ex.terminal_goal and kk == N - 1):
            for i in range(b):
                g.append(ca.sumsqr(XA[i][kk][:d] - XL[kk][:d]) - dc[i] ** 2)
    if ex.terminal_goal:
        g.append(XL[N - 1] - xlg)
        for i in range(b):
            g.append(XA[i][N - 1] - xag[i])
    n_eq = ca.vertcat(*g).shape[0]
    if gamma_idx is not None:  # γ ≥ 0: the cables pull
        g.append(W(gamma_idx))
    g = ca.vertcat(*g)
    ng = g.shape[0]
    ubg = np.zeros(ng)
    ubg[n_eq:] = np.inf

    nlp = {"x": w, "p": p, "f": J, "g": g}
    opts = {
        "print_time": False,
        "ipopt.print_level": print_level,
        "ipopt.sb": "yes",
        "ipopt.linear_solver": "mumps",
    }
    for key, val in ipopt_options.items():
        opts["ipopt." + key] = val
    solver = ca.nlpsol("joint", "ipopt", nlp, opts)
    cost_fn = ca.Function("cost", [w, p], [J])
    g_fn = ca.Function("g", [w, p], [g])
    return JointNLP(
        ex,
        b,
        solver,
        np.zeros(ng),
        ubg,
        nw,
        p.shape[0],
        xl_idx,
        ul_idx,
        xa_idx,
        ua_idx,
        time.perf_counter() - t0,
        cost_fn,
        g_fn,
        quat_mode,
        gamma_idx,
    )


# ----------------------------------------------------------------------------- problem data
def formation(
    experiment="C",
    b=3,
    radius=RADIUS,
    height=HEIGHT,
    azimuth_offset=0.0,
    load_start=None,
    load_goal=None,
    agent_mass=None,
    load_mass=None,
    cable_length=None,
):
    """Initial/goal states, masses and cable lengths of one problem instance."""
    ex = EXPERIMENTS[experiment]
    d, nx = ex.dim, ex.nx
    if load_start is None:
        load_start = np.zeros(d)
    if load_goal is None:
        load_goal = np.zeros(d)
        load_goal[0] = 10.0
    load_start = np.asarray(load_start, float).reshape(d)
    load_goal = np.asarray(load_goal, float).reshape(d)
    if ex.name == "A":
        # (∓0.7071, 0.7071) as published, taken exactly as ∓√½ so that |r_i - r_load| = 1:
        # with 0.7071 the problem is infeasible by 1e-5 (x_N = x_goal at rest and semi-
        # implicit Euler force p_{N-1} = p_N, whose cable length is then 0.99999)
        h = np.sqrt(0.5)
        offs = np.array([[-h, h], [h, h]])
        cable = np.ones(2) if cable_length is None else np.broadcast_to(cable_length, (2,))
    else:
        th = 2 * np.pi * np.arange(b) / b + azimuth_offset
        offs = np.stack([radius * np.cos(th), radius * np.sin(th), np.full(b, height)], 1)
        if cable_length is None:
            cable_length = np.sqrt(radius**2 + height**2)
        cable = np.broadcast_to(np.asarray(cable_length, float), (b,)).copy()
    xl0 = np.concatenate([load_start, np.zeros(d)])
    xlg = np.concatenate([load_goal, np.zeros(d)])
    xa0 = np.zeros((b, nx))
    xag = np.zeros((b, nx))
    for i in range(b):
        if ex.agent == "quadrotor":
            xa0[i] = np.concatenate([load_start + offs[i], [1, 0, 0, 0], np.zeros(6)])
            xag[i] = np.concatenate([load_goal + offs[i], [1, 0, 0, 0], np.zeros(6)])
        else:
            xa0[i] = np.concatenate([load_start + offs[i], np.zeros(d)])
            xag[i] = np.concatenate([load_goal + offs[i], np.zeros(d)])
    m_a = np.broadcast_to(
        np.asarray(ex.agent_mass if agent_mass is None else agent_mass, float), (b,)
    ).copy()
    m_l = float(ex.load_mass if load_mass is None else load_mass)
    return dict(xl0=xl0, xa0=xa0, xlg=xlg, xag=xag, m_agent=m_a, m_load=m_l, cable=cable)


def initial_guess(
    nlp: JointNLP,
    prob: dict,
    init="straight_line",
    tension="vertical",
    rotors="with_cable",
    seed=0,
    velocity="constant",
):
    """Initial guess arrays (XL (N,2d), UL (N-1,bd), XA (b,N,nx), UA (b,N-1,nu)).

    init:
      "straight_line": every body's position linear start -> goal over the knots,
        velocity constant (goal - start)/tf at every knot (knot 1 is the fixed initial
        state anyway), identity attitude, zero rates; cable forces from static equilibrium
        along the straight-line cable directions; actuation at static hover.
        tension: "vertical" -> each cable tension m_load g / (b cos(alpha)) so the cables
        together hold the load's weight (vertical component m_load g / b per cable);
        "weight_over_b" -> force magnitude m_load g / b along the cable.
        rotors: "with_cable" -> total thrust m g minus the cable's vertical force on the
        agent (split over the 4 rotors); "quad_only" -> m g / 4 per rotor.
      "hover": states held at the start, rotors m g / 4 (actuation m g up), forces 0.
      dict with keys load_states, load_controls, agent_states, agent_controls: warm start.
    """
    ex, b = nlp.ex, nlp.b
    N, d, nx, nu = ex.N, ex.dim, ex.nx, ex.nu
    if isinstance(init, dict):
        return (
            np.asarray(init["load_states"]),
            np.asarray(init["load_controls"]),
            np.asarray(init["agent_states"]),
            np.asarray(init["agent_controls"]),
        )
    xl0, xlg, xa0, xag = prob["xl0"], prob["xlg"], prob["xa0"], prob["xag"]
    m_a, m_l = prob["m_agent"], prob["m_load"]
    tf = (N - 1) * ex.dt
    s = np.linspace(0.0, 1.0, N)[:, None]
    XL = np.zeros((N, 2 * d))
    XA = np.zeros((b, N, nx))
    UL = np.zeros((N - 1, b * d))
    UA = np.zeros((b, N - 1, nu))
    if init == "straight_line":
        XL[:, :d] = xl0[:d] + s * (xlg[:d] - xl0[:d])
        vs = np.ones((N, 1)) if velocity == "constant" else np.zeros((N, 1))
        if velocity == "interior":
            vs[1:-1] = 1.0
        XL[:, d:] = vs * (xlg[:d] - xl0[:d]) / tf
        for i in range(b):
            XA[i, :, :d] = xa0[i, :d] + s * (xag[i, :d] - xa0[i, :d])
            if ex.agent == "quadrotor":
                XA[i, :, 3] = 1.0
                XA[i, :, 7:10] = vs * (xag[i, :3] - xa0[i, :3]) / tf
            else:
                XA[i, :, d:] = vs * (xag[i, :d] - xa0[i, :d]) / tf
        for k in range(N - 1):
            for i in range(b):
                rel = XA[i, k, :d] - XL[k, :d]
                e = rel / np.linalg.norm(rel)
                if tension == "vertical":
                    T = m_l * G / (b * e[-1])
                elif tension == "weight_over_b":
                    T = m_l * G / b
                elif tension == "zero":
                    T = 0.0
                else:
                    raise ValueError(tension)
                f_load = T * e
                UL[k, i * d : (i + 1) * d] = f_load
                f_agent = -f_load
                UA[i, k, ex.nact :] = f_agent
                if ex.agent == "quadrotor":
                    thrust = m_a[i] * G - (f_agent[2] if rotors == "with_cable" else 0.0)
                    UA[i, k, :4] = thrust / 4
                else:
                    up = np.zeros(d)
                    up[-1] = m_a[i] * G
                    UA[i, k, :d] = up - (f_agent if rotors == "with_cable" else 0.0)
    elif init == "hover":
        XL[:] = xl0
        for i in range(b):
            XA[i, :] = xa0[i]
            if ex.agent == "quadrotor":
                UA[i, :, :4] = m_a[i] * G / 4
            else:
                UA[i, :, d - 1] = m_a[i] * G
    elif init == "random":  # R19's experiment-B style: controls uniform [0, 1), states at start
        rng = np.random.default_rng(seed)
        XL[:] = xl0
        for i in range(b):
            XA[i, :] = xa0[i]
        UL = rng.random(UL.shape)
        UA = rng.random(UA.shape)
    else:
        raise ValueError(f"unknown init {init!r}")
    return XL, UL, XA, UA


# ----------------------------------------------------------------------------- solve
def solve_joint(
    experiment="C",
    b=None,
    radius=RADIUS,
    height=HEIGHT,
    azimuth_offset=0.0,
    load_start=None,
    load_goal=None,
    agent_mass=None,
    load_mass=None,
    cable_length=None,
    init="straight_line",
    print_level=0,
    tension="vertical",
    rotors="with_cable",
    velocity="constant",
    ipopt_options=None,
    quat_mode="rotation",
    nlp: JointNLP | None = None,
    cable_direction="free",
):
    """Solve one joint problem with Ipopt; the NLP of this shape is built once and cached.

    Returns dict(cost, max_violation (max |c| over all equality constraints, squared
    distance form), max_cable_error_m, iterations, solve_time_s (Ipopt call only),
    build_time_s (of the cached build; 0.0 when reused), success, status, load_states
    (N, 2d), agent_states (b, N, nx), load_controls (N-1, b d, force ON the load from
    cable i at columns i d..(i+1) d-1), agent_controls (b, N-1, nu), t (N,), model
    (summary.json-style dict for reference_sim.resimulate)).
    """
    ex = EXPERIMENTS[experiment]
    if b is None:
        b = 2 if experiment == "A" else 3
    fresh = nlp is None and not _is_cached(
        experiment, b, print_level, ipopt_options, quat_mode, cable_direction
    )
    if nlp is None:
        nlp = build_nlp(experiment, b, print_level, ipopt_options, quat_mode, cable_direction)
    prob = formation(
        experiment,
        b,
        radius,
        height,
        azimuth_offset,
        load_start,
        load_goal,
        agent_mass,
        load_mass,
        cable_length,
    )
    par = nlp.pack_params(
        prob["xl0"],
        prob["xa0"],
        prob["xlg"],
        prob["xag"],
        prob["m_agent"],
        prob["m_load"],
        prob["cable"],
    )
    XL0, UL0, XA0, UA0 = initial_guess(nlp, prob, init, tension, rotors, velocity=velocity)
    w0 = nlp.pack_w(XL0, UL0, XA0, UA0)
    t0 = time.perf_counter()
    sol = nlp.solver(x0=w0, p=par, lbg=nlp.lbg, ubg=nlp.ubg)
    solve_time = time.perf_counter() - t0
    stats = nlp.solver.stats()
    w = np.asarray(sol["x"]).ravel()
    gval = np.asarray(sol["g"]).ravel()
    gval = np.where(np.isinf(nlp.ubg), np.minimum(gval, 0.0), gval)  # γ ≥ 0 rows: violations
    XL, UL, XA, UA = nlp.unpack_w(w, prob["xl0"], prob["xa0"])
    d = ex.dim
    cab = np.stack(
        [
            np.abs(np.linalg.norm(XA[i, :, :d] - XL[:, :d], axis=1) - prob["cable"][i])
            for i in range(b)
        ]
    )
    model = dict(
        dim=d,
        agent=ex.agent,
        num_agents=b,
        cable_model="force",
        cable_direction="along" if nlp.gamma_idx is not None else "free",
        integrator=ex.integrator,
        dt=ex.dt,
        N=ex.N,
        agent_mass=prob["m_agent"].tolist(),
        load_mass=prob["m_load"],
        cable_length=prob["cable"].tolist(),
        inertia=list(INERTIA),
        arm_length=ARM,
        km=KM,
        report_compat=False,
        quat_mode=nlp.quat_mode,
    )
    return dict(
        cost=float(sol["f"]),
        max_violation=float(np.max(np.abs(gval))) if gval.size else 0.0,
        max_cable_error_m=float(cab.max()),
        iterations=int(stats.get("iter_count", -1)),
        solve_time_s=solve_time,
        build_time_s=nlp.build_time_s if fresh else 0.0,
        success=bool(stats.get("success", False)),
        status=str(stats.get("return_status", "")),
        load_states=XL,
        agent_states=XA,
        load_controls=UL,
        agent_controls=UA,
        t=ex.dt * np.arange(ex.N),
        model=model,
    )


def _is_cached(
    experiment, b, print_level, ipopt_options, quat_mode="rotation", cable_direction="free"
):
    key = _cache_key(experiment, b, print_level, ipopt_options, quat_mode, cable_direction)
    return key in _NLP_CACHE


def to_result_npz(res: dict) -> dict:
    """Arrays in the result.npz format of jaxadmm (for reference_sim.resimulate)."""
    return {
        k: np.asarray(res[k])
        for k in ("t", "load_states", "load_controls", "agent_states", "agent_controls")
    }


# ----------------------------------------------------------------------------- main
def _resim_check(res):
    import os
    import sys

    here = os.path.dirname(os.path.abspath(__file__))
    sys.path.insert(0, os.path.join(here, "..", "..", "tests"))
    from reference_sim import resimulate  # our own independent NumPy simulator

    out = resimulate(to_result_npz(res), res["model"])
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--experiments", default="ABC")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--print-level", type=int, default=0)
    ap.add_argument("--quat-mode", default="rotation", choices=QUAT_MODES)
    ap.add_argument("--velocity", default="constant", choices=("constant", "zero", "interior"))
    args = ap.parse_args(argv)
    for name in args.experiments:
        times, res = [], None
        for _ in range(args.repeats):
            res = solve_joint(
                name, print_level=args.print_level, quat_mode=args.quat_mode, velocity=args.velocity
            )
            times.append(res["solve_time_s"])
        nlp = build_nlp(name, 2 if name == "A" else 3, args.print_level, quat_mode=args.quat_mode)
        resim = _resim_check(res)
        print(
            f"{name}: cost {res['cost']:.6f}  iterations {res['iterations']}  "
            f"median solve {np.median(times) * 1e3:.1f} ms (min {min(times) * 1e3:.1f}, "
            f"max {max(times) * 1e3:.1f})  build {nlp.build_time_s * 1e3:.0f} ms  "
            f"max|c| {res['max_violation']:.2e}  cable err {res['max_cable_error_m']:.2e} m  "
            f"status {res['status']}  resim max state err {resim['max_state_error']:.2e}"
        )


if __name__ == "__main__":
    main()
