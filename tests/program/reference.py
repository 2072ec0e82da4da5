#!/usr/bin/env python3
"""An independent reference for `trident program time --timing time_optimal`: PyPI toppra.

    reference.py check-model --trident BIN --robot FILE [--states N] [--seed K] [--json]
        compare `trident program model` (actuator torques for task-space states) with this
        file's own copy of Trident's model, at N random states of the workspace
    reference.py compare --trident BIN --robot FILE --workdir DIR [--torque-nm X]... [--json]
        time the test paths with trident and with toppra under the same limits and compare
    reference.py self-test [--robot FILE] [--json]
        check this file's path derivatives and model against finite differences
    reference.py bench --trident BIN --robot FILE --workdir DIR [--runs N] [--json]
        the table of scripts/program-bench: the profile at 0.5 m/s, the time-optimal timing
        (defaults; bang-bang, frictionless) and toppra on the bench paths, trident's compute time

Why: the time-optimal timing of a motion program is only as good as its optimum, which nothing
in Trident can check on its own. toppra (Pham & Pham, "A new approach to time-optimal path
parameterization based on reachability analysis", IEEE T-RO 2018) is a published, widely used
solver written by others; given the same path, the same dynamics and the same limits it must
find the same minimum time. The dynamics are a Python copy of Trident's model (control/src/
kinematics.rs, dynamics.rs, robot.rs: per-chain inverse kinematics, the velocity map S, the
task-space Me and Ce, the minimum-norm torque distribution (S^T)^+ = S (S^T S)^-1), checked
against `trident program model` first so that a wrong copy fails loudly before any time is
compared.

The limits, as trident's time-optimal timing applies them, each given to toppra exactly:
  |tau_i| <= margin * torque_nm     SecondOrderConstraint on (S^T)^+ (Me xdd + Ce(x, xd) xd)
  |xdd| <= 60 m/s^2 (32-gon)        SecondOrderConstraint on xdd = p' sdd + p'' sd^2:
                                    |<xdd, d_k>| <= 60 cos(pi/32), d_k = (cos k pi/16, sin k pi/16)
  |xd| <= min(2 m/s, F)             JointVelocityConstraint on the path coordinate s (s' = 1)
  |theta_dot_i| <= 12 rad/s         JointVelocityConstraint on theta_i (theta' = S p')
toppra's geometric path has the coordinates [x, y, s, theta_1, theta_2, theta_3] (arc length and
the active angles by inverse kinematics), with exact first and second derivatives. The path
starts and ends at rest. Friction is not part of the comparison (the robot files written here
are frictionless); the model check covers it.

Exit status: 0 when everything agrees, 1 on a disagreement (the message says which), 2 on bad
usage or a trident command that fails.
"""

import argparse
import csv
import importlib.metadata
import io
import json
import math
import os
import re
import subprocess
import sys
import time
import tomllib

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint
from toppra.interpolator import AbstractGeometricPath

# --- the limits trident's time-optimal timing applies (besides the robot file's torque) ---------
MAX_SPEED_M_S = 2.0
MAX_ACCEL_M_S2 = 60.0
ACCEL_DIRECTIONS = 16  # the 32-gon inscribed in the disc of radius MAX_ACCEL_M_S2
MAX_JOINT_SPEED_RAD_S = 12.0

# --- the comparison's tolerances -----------------------------------------------------------------
MODEL_RTOL = 1e-9
MODEL_ATOL_NM = 1e-9
DURATION_RTOL = 0.02
TORQUE_OVERSHOOT = 0.01
GRIDPOINTS = 2000
LOW_TORQUE_NM = 6.0
SINGULAR_EPS = 1e-9


def fail(message):
    print(f"reference.py: {message}", file=sys.stderr)
    sys.exit(1)


def usage_error(message):
    print(f"reference.py: {message}", file=sys.stderr)
    sys.exit(2)


# =================================================================================================
# Trident's model, copied from control/src/{robot,kinematics,dynamics,friction}.rs
# =================================================================================================


def per_joint(value):
    """A `PerJoint`: one number for all three joints or a list of three."""
    if isinstance(value, list):
        if len(value) != 3:
            usage_error(f"a per-joint list must have 3 values, got {value}")
        return np.array(value, dtype=float)
    return np.full(3, float(value))


class Model:
    """RobotDescription -> RobotModel: geometry, base parameters, friction, torque limit."""

    def __init__(self, description):
        chains = description["chain"]
        self.base = np.array([c["base_m"] for c in chains], dtype=float)
        self.l1 = np.array([c["active_link_m"] for c in chains], dtype=float)
        self.l2 = np.array([c["passive_link_m"] for c in chains], dtype=float)
        self.mode = np.array([float(c["working_mode"]) for c in chains])
        inertia = description.get("inertia")
        params = []
        for i, c in enumerate(chains):
            if all(k in c for k in ("a1_kg_m2", "a2_kg_m2", "a3_kg_m2")):
                params.append((c["a1_kg_m2"], c["a2_kg_m2"], c["a3_kg_m2"]))
            else:
                # BaseParameters::from_physical, Jr = N^2 J_rotor
                p = inertia
                jr = p["gear_ratio"] ** 2 * p["rotor_inertia_kg_m2"]
                a1 = (p["active_link_inertia_kg_m2"] + p["active_link_mass_kg"]
                      * p["active_link_com_m"] ** 2 + jr
                      + p["passive_link_mass_kg"] * self.l1[i] ** 2)
                a2 = p["passive_link_inertia_kg_m2"] + p["passive_link_mass_kg"] * p["passive_link_com_m"] ** 2
                a3 = p["passive_link_mass_kg"] * self.l1[i] * p["passive_link_com_m"]
                params.append((a1, a2, a3))
        self.params = np.array(params, dtype=float)
        if "end_effector_mass_kg" in description:
            self.me = float(description["end_effector_mass_kg"])
        elif inertia is not None:
            self.me = float(inertia["end_effector_mass_kg"])
        else:
            self.me = 0.0
        friction = description["friction"]
        self.fc = per_joint(friction["coulomb_nm"])
        self.fv = per_joint(friction["viscous_nm_s_per_rad"])
        self.sign_smoothing = float(friction["sign_smoothing_rad_s"])
        limits = description["limits"]
        self.torque_nm = float(limits["torque_nm"])
        self.min_sin_passive = float(limits["min_sin_passive"])
        self.min_sigma_u = float(limits["min_sigma_u"])
        self.home = np.array(description["home_m"], dtype=float)

    @staticmethod
    def load(path):
        with open(path, "rb") as f:
            return Model(tomllib.load(f))

    # --- kinematics.rs --------------------------------------------------------------------------
    def chain_pose(self, i, o):
        """Mechanism::chain_pose: (u_active, u_passive, sin_passive, cos_passive) or None."""
        l1, l2 = self.l1[i], self.l2[i]
        d = o - self.base[i]
        rho = math.hypot(d[0], d[1])
        lo, hi = abs(l1 - l2), l1 + l2
        if not math.isfinite(rho) or rho > hi * (1 + 1e-12) or rho < lo * (1 - 1e-12) or rho == 0.0:
            return None
        dh = d / rho
        cb = min(1.0, max(-1.0, (l1 * l1 + rho * rho - l2 * l2) / (2.0 * l1 * rho)))
        sb = self.mode[i] * math.sqrt(max(0.0, 1.0 - cb * cb))
        ua = np.array([dh[0] * cb - dh[1] * sb, dh[0] * sb + dh[1] * cb])
        b = self.base[i] + l1 * ua
        up = (o - b) / l2
        return ua, up, ua[0] * up[1] - ua[1] * up[0], ua @ up

    def poses(self, o):
        poses = [self.chain_pose(i, o) for i in range(3)]
        if any(p is None for p in poses):
            raise ValueError(f"({o[0]:.4f}, {o[1]:.4f}) m is out of reach")
        return poses

    def margins(self, poses):
        """Mechanism::margins: (min |sin theta_b|, sigma_min(U))."""
        min_sin = min(abs(p[2]) for p in poses)
        utu = sum(np.outer(p[1], p[1]) for p in poses)
        half = 0.5 * (utu[0, 0] + utu[1, 1])
        lam = half - math.sqrt(max(0.0, half * half - np.linalg.det(utu)))
        return min_sin, math.sqrt(max(0.0, lam))

    def velocity_map(self, poses):
        s = np.zeros((3, 2))
        for i, (_, up, sp, _) in enumerate(poses):
            if abs(sp) < SINGULAR_EPS:
                raise ValueError(f"chain {i + 1} is singular")
            s[i] = up / (self.l1[i] * sp)
        return s

    # --- dynamics.rs ----------------------------------------------------------------------------
    def evaluate(self, q, qd):
        """Dynamics::evaluate: (Me, Ce, S, theta_dot_a, theta_ddot_a - S qdd)."""
        poses = self.poses(q)
        s = self.velocity_map(poses)
        mass = np.eye(2) * self.me
        coriolis = np.zeros((2, 2))
        rates = np.zeros(3)
        sdot_qd = np.zeros(3)  # (dS/dt) qd: theta_ddot_a = S qdd + this
        for i, (ua, up, sb, cb) in enumerate(poses):
            l1, l2 = self.l1[i], self.l2[i]
            a1, a2, a3 = self.params[i]
            g = np.array([up / (l1 * sb), -ua / (l2 * sb)])
            ta_dot, phi_dot = g @ qd
            j_dot = np.column_stack([-l1 * ta_dot * ua, -l2 * phi_dot * up])
            g_dot = -g @ j_dot @ g
            m = np.array([[a1, a3 * cb], [a3 * cb, a2]])
            c = np.array([[0.0, -phi_dot], [ta_dot, 0.0]]) * (a3 * sb)
            mass += g.T @ m @ g
            coriolis += g.T @ (m @ g_dot + c @ g)
            rates[i] = ta_dot
            sdot_qd[i] = (g_dot @ qd)[0]
        off = 0.5 * (mass[0, 1] + mass[1, 0])
        mass[0, 1] = mass[1, 0] = off
        return mass, coriolis, s, rates, sdot_qd

    @staticmethod
    def torque_distribution(s):
        """Evaluation::torque_distribution: (S^T)^+ = S (S^T S)^-1 by the adjugate."""
        sts = s.T @ s
        det = sts[0, 0] * sts[1, 1] - sts[0, 1] * sts[1, 0]
        inv = np.array([[sts[1, 1], -sts[0, 1]], [-sts[1, 0], sts[0, 0]]]) / det
        return s @ inv

    def friction(self, rates, smooth=False):
        """fc sign(theta_dot) + fv theta_dot; exact sign (0 at 0) unless `smooth` (tanh(v/eps))."""
        sign = np.tanh(rates / self.sign_smoothing) if smooth else np.sign(rates)
        return self.fc * sign + self.fv * rates

    def rigid_torque(self, q, qd, qdd):
        """(S^T)^+ (Me qdd + Ce qd), no friction [N m]."""
        mass, coriolis, s, _, _ = self.evaluate(q, qd)
        return self.torque_distribution(s) @ (mass @ qdd + coriolis @ qd)

    def torque(self, q, qd, qdd, smooth=False):
        """The actuator torques the model predicts for (x, xd, xdd) [N m]."""
        mass, coriolis, s, rates, _ = self.evaluate(q, qd)
        return self.torque_distribution(s) @ (mass @ qdd + coriolis @ qd) + self.friction(rates, smooth)

    def joint_angles(self, q):
        return np.array([math.atan2(p[0][1], p[0][0]) for p in self.poses(q)])


def unwrap_near(angle, reference):
    return angle + 2 * math.pi * round((reference - angle) / (2 * math.pi))


# =================================================================================================
# Paths: analytic, arc-length parametrized, as toppra geometric paths and as G-code
# =================================================================================================


class Line:
    def __init__(self, p0, p1):
        self.p0, self.p1 = np.array(p0, float), np.array(p1, float)
        self.length = float(np.linalg.norm(self.p1 - self.p0))
        self.t = (self.p1 - self.p0) / self.length
        self.curvature = 0.0

    def eval(self, u):
        return self.p0 + u * self.t, self.t.copy(), np.zeros(2)

    def gcode(self, feed):
        return f"G1 X{mm(self.p1[0])} Y{mm(self.p1[1])} F{feed}"


class Arc:
    """From `start` about `centre`, sweeping `sweep` rad (positive: counter-clockwise)."""

    def __init__(self, centre, start, sweep):
        self.c, self.start = np.array(centre, float), np.array(start, float)
        r = self.start - self.c
        self.r = float(np.linalg.norm(r))
        self.phi0 = math.atan2(r[1], r[0])
        self.sweep = sweep
        self.k = 1.0 if sweep > 0 else -1.0
        self.length = self.r * abs(sweep)
        self.curvature = 1.0 / self.r
        self.end = self.eval(self.length)[0]

    def eval(self, u):
        phi = self.phi0 + self.k * u / self.r
        e = np.array([math.cos(phi), math.sin(phi)])
        n = np.array([-math.sin(phi), math.cos(phi)])
        return self.c + self.r * e, self.k * n, -e / self.r

    def gcode(self, feed):
        word = "G3" if self.sweep > 0 else "G2"
        i, j = self.c - self.start
        return f"{word} X{mm(self.end[0])} Y{mm(self.end[1])} I{mm(i)} J{mm(j)} F{feed}"


def mm(v):
    """Metres as G-code millimetres, with no rounding error that matters (1e-9 mm)."""
    text = f"{v * 1000.0:.9f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


class ProgramPath:
    """A tangent-continuous chain of lines and arcs, traversed without stopping."""

    def __init__(self, name, segments, feed_mm_min=120000):
        self.name = name
        self.segments = segments
        self.feed_mm_min = feed_mm_min
        self.ends = np.cumsum([seg.length for seg in segments])
        self.starts = np.concatenate([[0.0], self.ends[:-1]])
        self.length = float(self.ends[-1])
        for a, b in zip(segments, segments[1:]):
            pa, ta, _ = a.eval(a.length)
            pb, tb, _ = b.eval(0.0)
            assert np.linalg.norm(pa - pb) < 1e-12 and np.linalg.norm(ta - tb) < 1e-9, name

    @property
    def speed_cap(self):
        return min(MAX_SPEED_M_S, self.feed_mm_min / 60000.0)

    def segment(self, s):
        """The segment at s; at a junction the one with the larger curvature (the binding one)."""
        k = int(np.searchsorted(self.ends, s, side="left"))
        k = min(k, len(self.segments) - 1)
        if k + 1 < len(self.segments) and s >= self.ends[k] - 1e-15:
            if self.segments[k + 1].curvature > self.segments[k].curvature:
                k += 1
        return k

    def eval(self, s):
        s = min(max(s, 0.0), self.length)
        k = self.segment(s)
        return self.segments[k].eval(s - self.starts[k])

    def gcode(self):
        p0 = self.segments[0].eval(0.0)[0]
        lines = [f"; {self.name}: written by tests/program/reference.py", "G21 G90",
                 f"G0 X{mm(p0[0])} Y{mm(p0[1])}"]
        lines += [seg.gcode(self.feed_mm_min) for seg in self.segments]
        lines.append("M2")
        return "\n".join(lines) + "\n"


def line_path():
    return ProgramPath("line", [Line((0.22, 0.19), (0.35, 0.29))])


def circle_path(radius, centre=(0.29, 0.25)):
    cx, cy = centre
    return ProgramPath(f"circle-r{radius * 1000:g}mm", [Arc(centre, (cx, cy + radius), 2 * math.pi)])


def square_path(side=0.08, fillet=0.01, centre=(0.29, 0.25)):
    cx, cy = centre
    h, f = side / 2, fillet
    segs = []
    # From the middle of the bottom side, counter-clockwise: side, quarter arc, ... back there.
    corners = [((cx + h - f, cy - h + f), (1, 0)), ((cx + h - f, cy + h - f), (0, 1)),
               ((cx - h + f, cy + h - f), (-1, 0)), ((cx - h + f, cy - h + f), (0, -1))]
    p = np.array([cx, cy - h])
    for c, d in corners:
        c = np.array(c)
        d = np.array(d, float)
        # the side ends where the fillet starts: the centre minus f along the inward normal
        normal_in = np.array([-d[1], d[0]])
        q = c - f * normal_in
        segs.append(Line(p, q))
        arc = Arc(c, q, math.pi / 2)
        segs.append(arc)
        p = arc.end
    segs.append(Line(p, (cx, cy - h)))
    return ProgramPath(f"square-{side * 1000:g}mm-fillet{fillet * 1000:g}mm", segs)


class JointPath(AbstractGeometricPath):
    """toppra's geometric path [x, y, s, theta_1, theta_2, theta_3] with exact derivatives."""

    def __init__(self, path, model):
        super().__init__()
        self.path, self.model = path, model
        self._cache = {}
        # The angles' branches, unwrapped along the path from its start.
        self._branch = []
        prev = None
        for s in np.linspace(0.0, path.length, 4001):
            a = model.joint_angles(path.eval(s)[0])
            if prev is not None:
                a = np.array([unwrap_near(a[i], prev[i]) for i in range(3)])
            self._branch.append((s, a))
            prev = a
        self._branch_s = np.array([b[0] for b in self._branch])

    def _point(self, s):
        s = float(s)
        hit = self._cache.get(s)
        if hit is not None:
            return hit
        x, xp, xpp = self.path.eval(s)
        _, _, smap, _, sdot = self.model.evaluate(x, xp)
        k = int(np.clip(np.searchsorted(self._branch_s, s), 0, len(self._branch) - 1))
        ref = self._branch[k][1]
        theta = np.array([unwrap_near(a, ref[i]) for i, a in enumerate(self.model.joint_angles(x))])
        out = (np.concatenate([x, [s], theta]),
               np.concatenate([xp, [1.0], smap @ xp]),
               np.concatenate([xpp, [0.0], smap @ xpp + sdot]))
        self._cache[s] = out
        return out

    def __call__(self, path_positions, order=0):
        if np.isscalar(path_positions):
            return self._point(path_positions)[order]
        return np.array([self._point(s)[order] for s in path_positions])

    @property
    def dof(self):
        return 6

    @property
    def path_interval(self):
        return np.array([0.0, self.path.length])


def accel_polygon():
    """Rows d_k and -d_k of the 32-gon; |<xdd, d_k>| <= 60 cos(pi/32)."""
    d = np.array([[math.cos(k * math.pi / ACCEL_DIRECTIONS), math.sin(k * math.pi / ACCEL_DIRECTIONS)]
                  for k in range(ACCEL_DIRECTIONS)])
    return np.vstack([d, -d]), MAX_ACCEL_M_S2 * math.cos(math.pi / (2 * ACCEL_DIRECTIONS))


def toppra_profile(path, model, torque_limit_nm, gridpoints=GRIDPOINTS):
    """toppra's time-optimal parametrization of `path`: the grid, sd and sdd on it."""
    jpath = JointPath(path, model)
    grid = np.linspace(0.0, path.length, gridpoints)

    def inv_dyn(q, qd, qdd):
        return model.rigid_torque(q[:2], qd[:2], qdd[:2])

    torque_f = np.vstack([np.eye(3), -np.eye(3)])
    torque_g = np.full(6, torque_limit_nm)
    torque = toppra.constraint.SecondOrderConstraint(
        inv_dyn, lambda _q: torque_f, lambda _q: torque_g, dof=6,
        discretization_scheme=toppra.constraint.DiscretizationType.Interpolation)

    poly_f, poly_bound = accel_polygon()
    poly_g = np.full(len(poly_f), poly_bound)
    accel = toppra.constraint.SecondOrderConstraint(
        lambda q, qd, qdd: np.asarray(qdd[:2], float), lambda _q: poly_f, lambda _q: poly_g, dof=6,
        discretization_scheme=toppra.constraint.DiscretizationType.Interpolation)

    vlim = np.array([[-np.inf, np.inf], [-np.inf, np.inf], [-path.speed_cap, path.speed_cap]]
                    + [[-MAX_JOINT_SPEED_RAD_S, MAX_JOINT_SPEED_RAD_S]] * 3)
    speed = toppra.constraint.JointVelocityConstraint(vlim)

    algo = toppra.algorithm.TOPPRA([torque, accel, speed], jpath, gridpoints=grid,
                                   solver_wrapper="seidel")
    sdd, sd, _ = algo.compute_parameterization(0.0, 0.0)
    if sd is None or np.isnan(sd).any():
        fail(f"{path.name}: toppra found no parametrization ({algo.problem_data.return_code})")
    return grid, sd, sdd


def toppra_time(path, model, torque_limit_nm, gridpoints=GRIDPOINTS):
    """toppra's minimum time for `path` and what binds where in its solution."""
    grid, sd, sdd = toppra_profile(path, model, torque_limit_nm, gridpoints)
    poly_f, poly_bound = accel_polygon()
    ds = np.diff(grid)
    duration = float(np.sum(2.0 * ds / (sd[:-1] + sd[1:])))

    # What binds where: each limit's use at each stage (gridpoint i, sd_i, sdd_i), over the path.
    use = {"torque": [], "acceleration": [], "speed": [], "joint_speed": []}
    peak_torque = 0.0
    for i in range(len(grid) - 1):
        x, xp, xpp = path.eval(grid[i])
        v = xp * sd[i]
        a = xp * sdd[i] + xpp * sd[i] ** 2
        tau = model.rigid_torque(x, v, a)
        peak_torque = max(peak_torque, float(np.max(np.abs(tau))))
        _, _, smap, _, _ = model.evaluate(x, v)
        use["torque"].append(np.max(np.abs(tau)) / torque_limit_nm)
        use["acceleration"].append(np.max(np.abs(poly_f @ a)) / poly_bound)
        use["speed"].append(sd[i] / path.speed_cap)
        use["joint_speed"].append(np.max(np.abs(smap @ v)) / MAX_JOINT_SPEED_RAD_S)
    use = {k: np.array(v) for k, v in use.items()}
    stacked = np.vstack(list(use.values()))
    binding = np.argmax(stacked, axis=0)
    active = np.max(stacked, axis=0) >= 0.98
    names = list(use.keys())
    share = {n: float(np.sum(ds[(binding == k) & active]) / path.length) for k, n in enumerate(names)}
    return {
        "duration_s": duration,
        "gridpoints": gridpoints,
        "peak_torque_nm": peak_torque,
        "peak_speed_m_s": float(np.max(sd)),
        "binding_share": share,
    }


# =================================================================================================
# Trident
# =================================================================================================


def run_trident(trident, args, stdin=None):
    try:
        out = subprocess.run([trident] + args, input=stdin, capture_output=True, text=True, timeout=600)
    except OSError as e:
        usage_error(f"cannot run {trident} ({e}): set --trident to the trident binary")
    if out.returncode != 0:
        usage_error(f"trident {' '.join(args)} exited {out.returncode}: {out.stderr.strip()}")
    return out.stdout


def read_csv(text, header):
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or rows[0] != header:
        fail(f"expected the CSV header {','.join(header)}, got {rows[0] if rows else 'nothing'}")
    return np.array([[float(v) for v in r] for r in rows[1:] if r], dtype=float).reshape(-1, len(header))


def random_states(model, count, seed):
    """Positions in the disc of radius 0.08 m about (0.29, 0.25), speeds up to 2 m/s,
    accelerations up to 60 m/s^2, in random directions."""
    rng = np.random.default_rng(seed)
    centre = np.array([0.29, 0.25])
    states = []
    while len(states) < count:
        r, a = 0.08 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        x = centre + r * np.array([math.cos(a), math.sin(a)])
        try:
            model.velocity_map(model.poses(x))
        except ValueError:
            continue

        def vec(limit):
            m, b = limit * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            return m * np.array([math.cos(b), math.sin(b)])

        states.append(np.concatenate([x, vec(MAX_SPEED_M_S), vec(MAX_ACCEL_M_S2)]))
    # One at rest, where the friction's sign is 0.
    states[0][2:] = 0.0
    return np.array(states)


def check_model(trident, robot, count=256, seed=20240917, smooth=False):
    model = Model.load(robot)
    states = random_states(model, count, seed)
    text = "x,y,vx,vy,ax,ay\n" + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in states)
    got = read_csv(run_trident(trident, ["program", "model", "--robot", robot], stdin=text),
                   ["tau1", "tau2", "tau3"])
    if got.shape[0] != len(states):
        fail(f"trident program model printed {got.shape[0]} rows for {len(states)} states")
    worst, worst_row = 0.0, None
    for k, row in enumerate(states):
        want = model.torque(row[0:2], row[2:4], row[4:6], smooth=smooth)
        err = np.abs(got[k] - want)
        excess = np.max(err / (MODEL_ATOL_NM + MODEL_RTOL * np.abs(want)))
        if excess > worst:
            worst, worst_row = excess, (k, row, want, got[k])
    result = {"states": len(states), "robot": robot, "worst_excess": worst}
    if worst > 1.0:
        k, row, want, g = worst_row
        fail(f"trident program model disagrees with the Python model at state {k} "
             f"(x,y,vx,vy,ax,ay) = {row.tolist()}: trident {g.tolist()} N m, Python {want.tolist()} N m "
             f"(tolerance rel {MODEL_RTOL} or abs {MODEL_ATOL_NM} N m) -- the Python copy of the model "
             f"or trident's model is wrong; no time is compared until they agree")
    return result


def robot_variant(source_text, torque_nm):
    """The robot description with friction off and the torque limit `torque_nm`."""
    text = re.sub(r"(?m)^coulomb_nm\s*=.*$", "coulomb_nm = 0.0", source_text)
    text = re.sub(r"(?m)^viscous_nm_s_per_rad\s*=.*$", "viscous_nm_s_per_rad = 0.0", text)
    text = re.sub(r"(?m)^torque_nm\s*=.*$", f"torque_nm = {torque_nm!r}", text)
    d = tomllib.loads(text)
    if (per_joint(d["friction"]["coulomb_nm"]).any() or per_joint(d["friction"]["viscous_nm_s_per_rad"]).any()
            or d["limits"]["torque_nm"] != torque_nm):
        usage_error("could not rewrite the robot description's friction and torque limit")
    return text


def test_paths(model):
    paths = [line_path(), circle_path(0.06), circle_path(0.03)]
    big = None
    for r in (0.09, 0.085, 0.08, 0.075):
        if path_in_workspace(circle_path(r), model):
            big = circle_path(r)
            break
    if big is None:
        fail("no circle of radius 0.075-0.09 m about (0.29, 0.25) keeps the singularity margins")
    paths.append(big)
    paths.append(square_path())
    for p in paths:
        if not path_in_workspace(p, model):
            fail(f"the test path {p.name} leaves the workspace or its singularity margins")
    return paths


def path_in_workspace(path, model):
    for s in np.linspace(0.0, path.length, 721):
        try:
            ms, mu = model.margins(model.poses(path.eval(s)[0]))
        except ValueError:
            return False
        if ms < model.min_sin_passive or mu < model.min_sigma_u:
            return False
    return True


def compare(trident, robot, workdir, torques):
    os.makedirs(workdir, exist_ok=True)
    with open(robot) as f:
        source = f.read()
    base_model = Model.load(robot)
    if not torques:
        torques = [base_model.torque_nm, LOW_TORQUE_NM]
    rows, failures = [], []
    for torque_nm in torques:
        robot_file = os.path.join(workdir, f"robot-{torque_nm:g}nm.toml")
        with open(robot_file, "w") as f:
            f.write(robot_variant(source, torque_nm))
        model = Model.load(robot_file)
        for path in test_paths(model):
            program = os.path.join(workdir, f"{path.name}.gcode")
            with open(program, "w") as f:
                f.write(path.gcode())
            out_csv = os.path.join(workdir, f"{path.name}-{torque_nm:g}nm.csv")
            report = json.loads(run_trident(trident, [
                "program", "time", program, "--robot", robot_file, "--timing", "time_optimal",
                "--smoothing", "none", "--torque-margin", "1.0", "--json", "--csv", out_csv]))
            with open(out_csv) as f:
                table = read_csv(f.read(), ["t", "x", "y", "vx", "vy", "ax", "ay", "tau1", "tau2", "tau3"])
            ref = toppra_time(path, model, torque_nm)
            # trident's rows re-evaluated by the Python model: the torques it predicts, the limit.
            peak, csv_gap = 0.0, 0.0
            for r in table:
                tau = model.torque(r[1:3], r[3:5], r[5:7])
                peak = max(peak, float(np.max(np.abs(tau))))
                csv_gap = max(csv_gap, float(np.max(np.abs(tau - r[7:10]))))
            t_trident = float(report["duration_s"])
            diff = (t_trident - ref["duration_s"]) / ref["duration_s"]
            row = {
                "path": path.name, "torque_nm": torque_nm, "length_m": path.length,
                "trident_length_m": report.get("length_m"),
                "trident_s": t_trident, "toppra_s": ref["duration_s"], "difference": diff,
                "peak_torque_nm": peak, "peak_over_limit": peak / torque_nm,
                "csv_torque_gap_nm": csv_gap, "csv_rows": int(table.shape[0]),
                "csv_max_step_s": float(np.max(np.diff(table[:, 0]))) if len(table) > 1 else 0.0,
                "toppra_peak_speed_m_s": ref["peak_speed_m_s"],
                "trident_peak_speed_m_s": report.get("peak_speed_m_s"),
                "binding_share": ref["binding_share"],
            }
            rows.append(row)
            what = f"{path.name} at {torque_nm:g} N m"
            if abs(diff) > DURATION_RTOL:
                failures.append(f"{what}: trident takes {t_trident:.4f} s, toppra {ref['duration_s']:.4f} s "
                                f"({100 * diff:+.2f} %, more than {100 * DURATION_RTOL:g} %)")
            if peak > torque_nm * (1 + TORQUE_OVERSHOOT):
                failures.append(f"{what}: trident's trajectory needs {peak:.3f} N m by the Python model, "
                                f"over the limit {torque_nm:g} N m by more than {100 * TORQUE_OVERSHOOT:g} %")
            if row["trident_length_m"] is not None and abs(row["trident_length_m"] - path.length) > 1e-6:
                failures.append(f"{what}: trident's path is {row['trident_length_m']} m long, this one "
                                f"{path.length} m: the G-code was read differently")
            if csv_gap > 1e-6 * max(1.0, peak):
                failures.append(f"{what}: the CSV's torques are up to {csv_gap:.3g} N m off the model's "
                                f"at the CSV's own states")
            if row["csv_max_step_s"] > 0.002 + 1e-9:
                failures.append(f"{what}: the CSV's rows are {row['csv_max_step_s']} s apart (at most 2 ms)")
    return rows, failures


def print_table(rows, out=sys.stdout):
    print(f"{'path':<28} {'limit N m':>9} {'trident s':>10} {'toppra s':>10} {'diff %':>7} "
          f"{'peak/limit':>10}  binding (share of path, toppra)", file=out)
    for r in rows:
        binding = ", ".join(f"{k} {100 * v:.0f}%" for k, v in r["binding_share"].items() if v >= 0.005)
        print(f"{r['path']:<28} {r['torque_nm']:>9g} {r['trident_s']:>10.4f} {r['toppra_s']:>10.4f} "
              f"{100 * r['difference']:>+7.2f} {r['peak_over_limit']:>10.4f}  {binding}", file=out)


# =================================================================================================
# Bench: scripts/program-bench's table (a benchmark, not a test: it prints and never fails on
# a number)
# =================================================================================================

PAPER_FEED_MM_MIN = 30000  # the paper's 0.5 m/s, for the jerk-limited profile
BENCH_RADII_M = (0.03, 0.06, 0.09)
PAPER_CIRCLE = "circle-r60mm"
COMPUTE_TARGET_MS = 50.0


def bench_paths():
    """The paper's line, its circle at 30, 60 and 90 mm and the 80 mm square with 10 mm fillets."""
    return [line_path()] + [circle_path(r) for r in BENCH_RADII_M] + [square_path()]


def with_feed(path, feed_mm_min):
    return ProgramPath(path.name, path.segments, feed_mm_min)


def trident_time(trident, program, args):
    """`trident program time PROGRAM ARGS --json`: (report, None), or (None, the first check
    error) where the program is not valid under that timing."""
    cmd = [trident, "program", "time", program] + args + ["--json"]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    except OSError as e:
        usage_error(f"cannot run {trident} ({e}): set --trident to the trident binary")
    try:
        report = json.loads(out.stdout)
    except json.JSONDecodeError:
        report = None
    if out.returncode == 0 and report is not None:
        return report, None
    if report is not None and report.get("valid") is False and report.get("errors"):
        return None, report["errors"][0]["message"]
    usage_error(f"{' '.join(cmd[1:])} exited {out.returncode}: {out.stderr.strip()}")


def bench(trident, robot, workdir, runs):
    os.makedirs(workdir, exist_ok=True)
    with open(robot) as f:
        source = f.read()
    shipped = Model.load(robot)
    frictionless = os.path.join(workdir, f"robot-frictionless-{shipped.torque_nm:g}nm.toml")
    with open(frictionless, "w") as f:
        f.write(robot_variant(source, shipped.torque_nm))
    model = Model.load(frictionless)
    rows = []
    for path in bench_paths():
        if not path_in_workspace(path, shipped):
            usage_error(f"the bench path {path.name} leaves the workspace or its singularity margins")
        row = {"path": path.name, "length_m": path.length}
        slow = os.path.join(workdir, f"{path.name}-F{PAPER_FEED_MM_MIN}.gcode")
        with open(slow, "w") as f:
            f.write(with_feed(path, PAPER_FEED_MM_MIN).gcode())
        report, error = trident_time(trident, slow, ["--robot", robot, "--timing", "profile"])
        row["profile_s"] = report["duration_s"] if report else None
        row["profile_error"] = error
        fast = os.path.join(workdir, f"{path.name}.gcode")
        with open(fast, "w") as f:
            f.write(path.gcode())
        for key, args in (("optimal", ["--robot", robot, "--timing", "time_optimal"]),
                          ("bang_bang", ["--robot", frictionless, "--timing", "time_optimal",
                                         "--smoothing", "none", "--torque-margin", "1.0"])):
            reports = []
            for _ in range(runs):
                report, error = trident_time(trident, fast, args)
                if report is None:
                    usage_error(f"trident's time-optimal timing rejects {path.name}: {error}")
                reports.append(report)
            row[f"{key}_s"] = reports[0]["duration_s"]
            row[f"{key}_smoothing_cost_s"] = reports[0]["smoothing_cost_s"]
            row[f"{key}_compute_ms"] = [r["compute_ms"] for r in reports]
            row[f"{key}_compute_ms_median"] = float(np.median(row[f"{key}_compute_ms"]))
        started = time.perf_counter()
        row["toppra_s"] = toppra_time(path, model, model.torque_nm)["duration_s"]
        row["toppra_wall_s"] = time.perf_counter() - started
        row["difference"] = (row["bang_bang_s"] - row["toppra_s"]) / row["toppra_s"]
        rows.append(row)
    return {"robot": robot, "torque_nm": shipped.torque_nm, "runs": runs, "rows": rows}


def print_bench(result, out=sys.stdout):
    rows, torque = result["rows"], result["torque_nm"]
    print(f"{'path':<26} {'profile s':>10} {'optimal s':>10} {'smooth s':>9} {'bang-bang s':>11} "
          f"{'toppra s':>9} {'diff %':>7} {'compute ms':>11}", file=out)
    notes = []
    for r in rows:
        if r["profile_s"] is None:
            notes.append(f"{r['path']}: {r['profile_error'].split('; ')[0]}")
            profile = f"invalid{len(notes)}"
        else:
            profile = f"{r['profile_s']:.4f}"
        print(f"{r['path']:<26} {profile:>10} {r['optimal_s']:>10.4f} {r['optimal_smoothing_cost_s']:>9.4f} "
              f"{r['bang_bang_s']:>11.4f} {r['toppra_s']:>9.4f} {100 * r['difference']:>+7.2f} "
              f"{r['optimal_compute_ms_median']:>11.1f}", file=out)
    print(f"profile: --timing profile at F{PAPER_FEED_MM_MIN} (0.5 m/s), the shipped robot\n"
          f"optimal: --timing time_optimal at F120000 (2 m/s; margin 0.8, jerk smoothing), the shipped "
          f"robot; smooth: its smoothing_cost_s\n"
          f"bang-bang: the same with --smoothing none --torque-margin 1.0, friction off; toppra: the same "
          f"path and limits ({torque:g} N m, friction off); diff: bang-bang against toppra\n"
          f"compute: optimal's compute_ms, the median of {result['runs']} runs", file=out)
    for k, note in enumerate(notes, 1):
        print(f"invalid{k}: {note}", file=out)
    paper = next((r for r in rows if r["path"] == PAPER_CIRCLE), None)
    if paper is not None:
        ms, bb = paper["optimal_compute_ms_median"], paper["bang_bang_compute_ms_median"]
        verdict = "within" if ms <= COMPUTE_TARGET_MS else "over"
        print(f"the paper's circle (r = 60 mm): time-optimal timing computed in {ms:.1f} ms "
              f"(median of {result['runs']}; bang-bang {bb:.1f} ms), {verdict} the "
              f"{COMPUTE_TARGET_MS:g} ms target", file=out)


# =================================================================================================
# Self-test: the path's derivatives and the model against finite differences
# =================================================================================================


def self_test(robot):
    model = Model.load(robot)
    worst = {}
    for path in test_paths(model):
        jp = JointPath(path, model)
        h = 1e-6
        for s in np.linspace(0.01 * path.length, 0.99 * path.length, 57):
            d1 = (jp(s + h) - jp(s - h)) / (2 * h)
            d2 = (jp(s + h, 1) - jp(s - h, 1)) / (2 * h)
            e1 = float(np.max(np.abs(d1 - jp(s, 1))))
            e2 = float(np.max(np.abs(d2 - jp(s, 2))))
            # across a junction the second derivative jumps: skip those points
            if min(abs(s - e) for e in path.ends) < 2 * h:
                continue
            worst[path.name] = max(worst.get(path.name, 0.0), e1, e2 / 10.0)
            if e1 > 1e-6 or e2 > 1e-3 * (1 + np.max(np.abs(d2))):
                fail(f"self-test: {path.name} at s = {s}: derivatives off by {e1}, {e2}")
    # Me and Ce: Ce qd = dMe/dt qd - grad(1/2 qd^T Me qd) (the Lagrangian), as dynamics.rs tests.
    rng = np.random.default_rng(1)
    for _ in range(100):
        q = np.array([0.29, 0.25]) + rng.uniform(-0.06, 0.06, 2)
        qd = rng.uniform(-1, 1, 2)
        h = 1e-6
        mass, cor, _, _, _ = model.evaluate(q, qd)
        m_dot = (model.evaluate(q + h * qd, qd)[0] - model.evaluate(q - h * qd, qd)[0]) / (2 * h)
        grad = np.array([(qd @ model.evaluate(q + h * e, qd)[0] @ qd - qd @ model.evaluate(q - h * e, qd)[0] @ qd)
                         / (2 * h) for e in np.eye(2)])
        expected = m_dot @ qd - 0.5 * grad
        if np.linalg.norm(cor @ qd - expected) > 1e-5 * (1 + np.linalg.norm(expected)):
            fail(f"self-test: Ce qd {cor @ qd} is not the Lagrangian's {expected} at {q}")
        tau = model.torque_distribution(model.evaluate(q, qd)[2]) @ np.array([3.0, -2.0])
        s = model.evaluate(q, qd)[2]
        if np.linalg.norm(s.T @ tau - np.array([3.0, -2.0])) > 1e-12:
            fail("self-test: the torque distribution is not a right inverse of S^T")
    return {"derivative_errors": worst, "paths": [p.name for p in test_paths(model)]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_model = sub.add_parser("check-model")
    p_model.add_argument("--trident", required=True)
    p_model.add_argument("--robot", required=True)
    p_model.add_argument("--states", type=int, default=256)
    p_model.add_argument("--seed", type=int, default=20240917)
    p_model.add_argument("--smooth-sign", action="store_true",
                         help="friction with the controller's tanh(v/eps) instead of the exact sign")
    p_model.add_argument("--json", action="store_true")
    p_cmp = sub.add_parser("compare")
    p_cmp.add_argument("--trident", required=True)
    p_cmp.add_argument("--robot", required=True)
    p_cmp.add_argument("--workdir", required=True)
    p_cmp.add_argument("--torque-nm", type=float, action="append", default=[],
                       help=f"torque limit(s) to compare at; default the robot's and {LOW_TORQUE_NM:g}")
    p_cmp.add_argument("--json", action="store_true")
    p_self = sub.add_parser("self-test")
    p_self.add_argument("--robot", default=os.path.join(os.path.dirname(__file__), "..", "..",
                                                        "assets", "robots", "default.toml"))
    p_self.add_argument("--json", action="store_true")
    p_bench = sub.add_parser("bench")
    p_bench.add_argument("--trident", required=True)
    p_bench.add_argument("--robot", required=True)
    p_bench.add_argument("--workdir", required=True)
    p_bench.add_argument("--runs", type=int, default=5, help="time-optimal runs per path (compute_ms median)")
    p_bench.add_argument("--json", action="store_true")
    args = parser.parse_args()
    versions = {"toppra_version": importlib.metadata.version("toppra"),
                "numpy_version": np.__version__}

    if args.command == "check-model":
        result = check_model(args.trident, args.robot, args.states, args.seed, args.smooth_sign)
        result.update(versions)
        print(json.dumps(result) if args.json else
              f"trident program model agrees with the Python model at {result['states']} states "
              f"(worst {result['worst_excess']:.3g} of the tolerance)")
    elif args.command == "compare":
        rows, failures = compare(args.trident, args.robot, args.workdir, args.torque_nm)
        if args.json:
            print(json.dumps({**versions, "rows": rows, "failures": failures}))
        else:
            print_table(rows)
        if failures:
            print_table(rows, sys.stderr)
            fail("; ".join(failures))
    elif args.command == "bench":
        if args.runs < 1:
            usage_error("--runs must be at least 1")
        result = bench(args.trident, args.robot, args.workdir, args.runs)
        result.update(versions)
        with open(os.path.join(args.workdir, "results.json"), "w") as f:
            json.dump(result, f, indent=1)
        if args.json:
            print(json.dumps(result))
        else:
            print_bench(result)
    else:
        result = self_test(args.robot)
        result.update(versions)
        print(json.dumps(result) if args.json else f"self-test passed: {result}")


if __name__ == "__main__":
    main()
