"""Two-virtual-leader scalable formation generation (seed 001; spec VIRTUAL_LEADER_FORMATION).

ROS-free core: geometry of the virtual-leader (VL) constraints (spec §4), the VL motions (§6) as
data-driven reference generators, the feedback-linearising laws (§5) and the follower controller.

Frames and units: inertial ``map`` frame, x east, y north, z **up** (m); angles CCW (rad); the
body frame of a vehicle is x forward, y left, z up. Vehicle i is told only its distance ``d_i``
from VL1, its angle ``theta_i`` from the VL1->VL2 direction and (3-D) its elevation ``alpha_i``;
its slot is ``r_i^d = r_1v + R_IB b_i`` with ``b_i = d_i [cos a cos t, cos a sin t, sin a]`` and
R_IB the *level* frame of the baseline (x along VL1->VL2, y horizontal, z as up as possible).

Design decisions (the spec is silent on the runtime; decided here):

(a) Inputs. A follower receives only the poses of vl1, vl2 and itself (no velocities), and the VL
    motion may be changed at runtime by the virtual-leader node, so it is *not* a follower
    parameter. The follower estimates the VL derivatives from the pose stream with a fixed-lag
    polynomial fit (:class:`PolyDerivativeEstimator`: cubic through the last 4 samples, using the
    true sample times, evaluated at the newest sample). For smooth VL motions at dt = 0.01 s the
    acceleration error is O(dt^2 * jerk') ~ 1e-6 m/s^2, i.e. invisible next to the spec's
    0.01 m criterion; a Kalman filter would add tuning and lag for nothing on noise-free poses.
    During the first three samples the fit degrades gracefully (order = samples - 1; one sample:
    zero VL velocity/acceleration), a 0.03 s feed-forward glitch.
    The own speed u is dead-reckoned: the command's ``linear.x`` is the speed the vehicle must
    reach at the end of the step (see (b)), and the world reaches it exactly, so
    ``u_{k+1} = u_cmd,k`` (exact in simulation, offline and DDS alike); ``u_0`` is the parameter
    ``initial_speed``. ``exact_reference`` (constructor keyword, offline/tests only) replaces the
    estimator with the analytic VL state of a :class:`VirtualLeaderMotion`.

(b) Command on the wire (body twist ``(6,)``). ``linear.x`` = commanded forward speed at the end
    of the held step, ``u_cmd = u + a dt``: the world applies the constant acceleration
    ``(u_cmd - u)/dt`` over the step (the speed-state unicycle's input a). 2-D: ``angular.z`` = yaw
    rate r. 3-D (pitch theta nose-up, yaw psi, no roll): the *physical* body rates of the Euler
    rates (theta', psi'): ``angular = [psi' sin(theta), -theta', psi' cos(theta)]`` (body y points
    left, so nose-up is a negative rotation about it); the world inverts it without singularity
    as ``theta' = -w_y``, ``psi' = w_x sin(theta) + w_z cos(theta)``.

(c) Sampling. The command is held over dt, so a law sampled at t_k lags by dt/2: steady error
    ~ dt/(2 k0) |d/dt slot acceleration| (2.5e-3 m for the literal VS at dt = 0.01 s, measured).
    With ``midpoint`` (default) the law is evaluated at t_k + dt/2 (VL fit extrapolated half a
    step, own state predicted with the previous command) and (a, r) are chosen so that the
    inertial acceleration at mid-step is the law's: second order, floor ~1e-6..7e-5 m, and the
    spec's continuous-time figures are reproduced (17.67 s / 22.74 s for the hexagon).

Singular cases (spec §5.5): the inverse of u is clamped, ``inv_u = sign+(u)/max(|u|, eps)``
(``inverse_eps`` >= 1e-3 m/s in the controller; the pure law functions accept eps = 0, the exact
law, which is undefined at u = 0); Law P degrades to Law C wherever ``rho < polar.rho_min`` (a
vehicle on or near VL1) and flags ``distance_clamped``; Law C is regular there. VL1 = VL2
(|p| < 1e-6 m) raises :class:`DegenerateBaselineError` in the geometry; the controller rejects such
an input (``input_rejected``: holds its speed with zero turn rate). 3-D: ``1/cos(theta)`` is
clamped at ``cos_min`` and the pitch rate is cut when ``|theta| >= pitch_limit`` pushes outward.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from formation_ctrl.params import ParameterError, ParamSpec, validate_params
from formation_ctrl.pose import euler_to_quat, quat_to_euler
from formation_ctrl.safety import SAFETY_PARAMETERS, SafeController, wrap_safety

MIN_BASELINE = 1e-6  # m: |VL2 - VL1| below this has no frame B


class DegenerateBaselineError(ValueError):
    """VL1 and VL2 coincide (or the 3-D baseline is vertical): frame B is undefined."""


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles mapped to (-pi, pi] (rad)."""
    return np.arctan2(np.sin(a), np.cos(a))


def _cross2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar cross product ``a_x b_y - a_y b_x`` over the last axis."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _rot90(a: np.ndarray) -> np.ndarray:
    """``S a``: planar vectors ``(..., 2)`` turned CCW by 90 deg."""
    return np.stack([-a[..., 1], a[..., 0]], axis=-1)


# --------------------------------------------------------------------------------------------
# Geometry (spec §4)
# --------------------------------------------------------------------------------------------

def angle_rates(p: np.ndarray, pd: np.ndarray, pdd: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angle of a planar vector and its exact first two time derivatives (spec §4.1).

    Args:
        p, pd, pdd: ``(..., 2)`` vector and its first and second derivatives.

    Returns:
        ``(phi, omega, omega_dot)`` (rad, rad/s, rad/s^2), ``phi = atan2(p_y, p_x)``.

    Raises:
        DegenerateBaselineError: if ``|p| < MIN_BASELINE``.
    """
    n2 = np.sum(p * p, axis=-1)
    if np.any(n2 < MIN_BASELINE ** 2):
        raise DegenerateBaselineError(
            "VL1 and VL2 coincide (|p| < 1e-6 m): the baseline frame B is undefined")
    c1 = _cross2(p, pd)
    omega = c1 / n2
    omega_dot = _cross2(p, pdd) / n2 - 2.0 * np.sum(p * pd, axis=-1) * c1 / n2 ** 2
    return np.arctan2(p[..., 1], p[..., 0]), omega, omega_dot


def slot_offsets(distance: np.ndarray, bearing: np.ndarray,
                 elevation: np.ndarray | float = 0.0) -> np.ndarray:
    """Slot coordinates ``b_i`` ``(N, 3)`` in frame B (m) from d (m), theta and alpha (rad)."""
    d, th, al = np.broadcast_arrays(np.asarray(distance, float), np.asarray(bearing, float),
                                    np.asarray(elevation, float))
    return np.stack([d * np.cos(al) * np.cos(th), d * np.cos(al) * np.sin(th),
                     d * np.sin(al)], axis=-1)


def desired_planar(r1: np.ndarray, v1: np.ndarray, a1: np.ndarray, p: np.ndarray,
                   pd: np.ndarray, pdd: np.ndarray, distance: np.ndarray, bearing: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired positions of the slots and their exact derivatives, 2-D (spec §4.1).

    ``r^d = r_1v + d R(theta) q``, ``r^d' = r_1v' + d R(theta) omega S q``,
    ``r^d'' = r_1v'' + d R(theta)(omega' S q - omega^2 q)`` with ``q = p/|p|``.

    Args:
        r1, v1, a1: ``(2,)`` (or ``(N, 2)``) VL1 position (m), velocity (m/s), acceleration (m/s^2).
        p, pd, pdd: baseline ``p = r_2v - r_1v`` and its derivatives, same shapes.
        distance, bearing: ``(N,)`` d_i (m) and theta_i (rad, CCW from VL1->VL2).

    Returns:
        ``(rd, vd, ad)`` each ``(N, 2)``, inertial frame.
    """
    phi, om, omd = angle_rates(p, pd, pdd)
    ang = np.asarray(phi)[..., None] + np.asarray(bearing, float)    # (N,) absolute angle
    d = np.asarray(distance, float)
    c = np.stack([np.cos(ang), np.sin(ang)], axis=-1) * d[..., None]  # d R(theta) q
    sc = _rot90(c)
    om, omd = np.asarray(om)[..., None], np.asarray(omd)[..., None]
    rd = r1 + c
    vd = v1 + om * sc
    ad = a1 + omd * sc - om ** 2 * c
    return rd, vd, ad


def level_frame(p: np.ndarray) -> np.ndarray:
    """Rotation ``R_IB`` ``(3, 3)`` of the level frame of the baseline p ``(3,)`` (spec §4.2).

    Columns: x_B = p/|p|, y_B horizontal to the left, z_B in the vertical plane of p, up.

    Raises:
        DegenerateBaselineError: |p| < 1e-6 m or the baseline is vertical.
    """
    p = np.asarray(p, float)
    h = math.hypot(p[0], p[1])
    if h < MIN_BASELINE:
        raise DegenerateBaselineError("VL1 and VL2 coincide or the baseline is vertical: "
                                      "the level frame B is undefined")
    phi, gam = math.atan2(p[1], p[0]), math.atan2(p[2], h)
    cf, sf, cg, sg = math.cos(phi), math.sin(phi), math.cos(gam), math.sin(gam)
    return np.array([[cg * cf, -sf, -sg * cf], [cg * sf, cf, -sg * sf], [sg, 0.0, cg]])


def desired_spatial(r1: np.ndarray, v1: np.ndarray, a1: np.ndarray, p: np.ndarray,
                    pd: np.ndarray, pdd: np.ndarray, offsets: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Desired positions and exact derivatives in 3-D with the level frame (spec §4.2).

    ``R_IB = Rz(phi) Ry'(gamma)``, phi the azimuth and gamma the elevation of p; then
    ``r^d = r_1v + Rz(phi) c(gamma)`` with ``c = [cg bx - sg bz, by, sg bx + cg bz]`` and
    ``(Rz c)'' = Rz(S3^2 c phi'^2 + 2 S3 c_g phi' gamma' + c_gg gamma'^2 + S3 c phi'' + c_g gamma'')``.
    Exact for any non-vertical baseline (also when VL2 is not level with VL1).

    Args:
        r1, v1, a1, p, pd, pdd: ``(3,)`` VL1 state and baseline p = r_2v - r_1v with derivatives.
        offsets: ``(N, 3)`` slot coordinates b_i in B (m), see :func:`slot_offsets`.

    Returns:
        ``(rd, vd, ad)`` each ``(N, 3)``.
    """
    ph, phd, phdd = p[:2], pd[:2], pdd[:2]
    phi, phid, phidd = angle_rates(ph, phd, phdd)
    h = math.sqrt(float(ph @ ph))
    hd = float(ph @ phd) / h
    hdd = (float(phd @ phd) - hd * hd) / h + float(ph @ phdd) / h
    gvec = np.array([h, p[2]])
    _, gamd, gamdd = angle_rates(gvec, np.array([hd, pd[2]]), np.array([hdd, pdd[2]]))
    gam = math.atan2(p[2], h)
    cg, sg = math.cos(gam), math.sin(gam)
    b = np.asarray(offsets, float)
    c = np.stack([cg * b[:, 0] - sg * b[:, 2], b[:, 1], sg * b[:, 0] + cg * b[:, 2]], axis=-1)
    cgv = np.stack([-c[:, 2], np.zeros(len(c)), c[:, 0]], axis=-1)          # dc/dgamma
    cgg = -np.stack([c[:, 0], np.zeros(len(c)), c[:, 2]], axis=-1)          # d2c/dgamma2
    s3c = np.stack([-c[:, 1], c[:, 0], np.zeros(len(c))], axis=-1)          # S3 c
    s3cg = np.stack([-cgv[:, 1], cgv[:, 0], np.zeros(len(c))], axis=-1)     # S3 c_g
    s3s3c = np.stack([-c[:, 0], -c[:, 1], np.zeros(len(c))], axis=-1)       # S3^2 c
    rz = np.array([[math.cos(phi), -math.sin(phi), 0.0], [math.sin(phi), math.cos(phi), 0.0],
                   [0.0, 0.0, 1.0]])
    f1 = s3c * phid + cgv * gamd
    f2 = (s3s3c * phid ** 2 + 2.0 * s3cg * phid * gamd + cgg * gamd ** 2 + s3c * phidd
          + cgv * gamdd)
    return r1 + c @ rz.T, v1 + f1 @ rz.T, a1 + f2 @ rz.T


def measured_spec(r1: np.ndarray, p: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Realised [distance (m), bearing (rad), elevation (rad)] ``(N, 3)`` of positions ``(N, 3)``.

    Coordinates of ``pos - r1`` in the level frame of p (2-D: give z = 0).
    """
    b = (np.asarray(pos, float) - r1) @ level_frame(p)
    return np.stack([np.linalg.norm(b, axis=-1), np.arctan2(b[:, 1], b[:, 0]),
                     np.arctan2(b[:, 2], np.hypot(b[:, 0], b[:, 1]))], axis=-1)


# --------------------------------------------------------------------------------------------
# Virtual-leader motions (spec §6): data-driven reference generators
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class VLState:
    """Exact state of both virtual leaders at one time: ``(3,)`` arrays, inertial (m, m/s, m/s^2)."""

    r1: np.ndarray
    v1: np.ndarray
    a1: np.ndarray
    r2: np.ndarray
    v2: np.ndarray
    a2: np.ndarray


def _num(cfg: Mapping[str, Any], key: str, field: str, default: float | None = None) -> float:
    value = cfg.get(key, default)
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value):
        raise ValueError(f"'{field}.{key}': expected a finite number, got {value!r}")
    return float(value)


def _vec(cfg: Mapping[str, Any], key: str, field: str, n: int) -> np.ndarray:
    value = cfg.get(key)
    if not isinstance(value, (list, tuple)) or len(value) not in (2, 3) or len(value) < n - 1 \
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                       and math.isfinite(v) for v in value):
        raise ValueError(f"'{field}.{key}': expected a list of {n} finite numbers, got {value!r}")
    out = np.zeros(3)
    out[:len(value)] = value
    return out


class VirtualLeaderMotion:
    """Motion of VL1 and VL2 (spec §6), a :class:`sim_world.scheme.ReferenceSource`.

    VL1 is a unicycle with constant speed ``u1`` (m/s), constant flight-path angle ``pitch``
    (rad, nose-up; 0 in 2-D) and yaw rate ``r1(t) = bias + amplitude sin(frequency t + phase)``.
    ``kind``:

    * ``literal`` (§6.1): VL2 is a horizontal unicycle with speed ``u2`` whose yaw rate keeps
      ``|p| = D`` by the Baumgarte rule (21) on the horizontal baseline (gains ``baumgarte:
      [k_b0, k_b1]``); VL2 moves vertically with VL1 (level with it). Needs u2 > u1 cos(pitch).
    * ``rigid`` (§6.2): VL2 is slaved, ``r_2v = r_1v + D [cos phi_B, sin phi_B, 0]`` with
      ``phi_B' = kappa r1(t)``.

    Both are ODEs in time only; they are integrated once by fixed-step RK4 (step ``h`` = 2.5 ms)
    into a lazily grown table (t >= 0 forward, t < 0 backward) and a query integrates from the
    nearest table time with one RK4 step, so poses/state are deterministic, agree to ~1e-10 m
    with the true solution and the derivatives are exact functions of the state.
    Time t is scenario time (s); the motion's epoch is t = 0.

    Raises (constructor): ValueError naming the field, e.g. VL1 = VL2 or u2 <= u1 (literal).
    """

    H = 0.0025  # s, RK4 table step

    def __init__(self, cfg: Mapping[str, Any], dimension: int = 2,
                 field: str = "virtual_leaders") -> None:
        self.kind = cfg.get("motion", "rigid")
        if self.kind not in ("literal", "rigid"):
            raise ValueError(f"'{field}.motion': {self.kind!r} is not one of literal, rigid")
        self.dimension = dimension
        vl1, vl2 = cfg.get("vl1"), cfg.get("vl2")
        if not isinstance(vl1, Mapping) or not isinstance(vl2, Mapping):
            raise ValueError(f"'{field}.vl1': vl1 and vl2 must be mappings")
        f1, f2 = f"{field}.vl1", f"{field}.vl2"
        r1 = _vec(vl1, "position", f1, dimension)
        r2 = _vec(vl2, "position", f2, dimension)
        if dimension == 2:
            r1[2] = r2[2] = 0.0
        if abs(r2[2] - r1[2]) > 1e-9:
            raise ValueError(f"'{f2}.position': VL2 must be level with VL1 (same z)")
        self.D = float(np.hypot(*(r2 - r1)[:2]))
        if self.D < MIN_BASELINE:
            raise ValueError(f"'{f2}.position': VL1 = VL2 (baseline {self.D:g} m): the frame B of "
                             "the virtual leaders is undefined; place VL2 away from VL1")
        self.u1 = _num(vl1, "speed", f1)
        self.pitch = _num(vl1, "pitch", f1, 0.0) if dimension == 3 else 0.0
        if abs(self.pitch) >= 1.5:
            raise ValueError(f"'{f1}.pitch': |pitch| must be < 1.5 rad")
        yr = vl1.get("yaw_rate", {}) or {}
        if not isinstance(yr, Mapping):
            raise ValueError(f"'{f1}.yaw_rate': expected a mapping bias/amplitude/frequency/phase")
        self.bias = _num(yr, "bias", f"{f1}.yaw_rate", 0.0)
        self.amp = _num(yr, "amplitude", f"{f1}.yaw_rate", 0.0)
        self.freq = _num(yr, "frequency", f"{f1}.yaw_rate", 0.0)
        self.phase = _num(yr, "phase", f"{f1}.yaw_rate", 0.0)
        psi1 = _num(vl1, "heading", f1)
        phib = math.atan2(r2[1] - r1[1], r2[0] - r1[0])
        self.u1h = self.u1 * math.cos(self.pitch)
        if self.kind == "literal":
            self.u2 = _num(vl2, "speed", f2)
            if self.u2 <= abs(self.u1h):
                raise ValueError(f"'{f2}.speed': the literal VS needs u2 > u1 (got u2 = {self.u2},"
                                 f" horizontal u1 = {self.u1h})")
            kb = cfg.get("baumgarte", [1.0, 2.0])
            if not (isinstance(kb, (list, tuple)) and len(kb) == 2 and all(
                    isinstance(k, (int, float)) and k > 0 for k in kb)):
                raise ValueError(f"'{field}.baumgarte': expected [k_b0, k_b1] > 0, got {kb!r}")
            self.kb0, self.kb1 = float(kb[0]), float(kb[1])
            if vl2.get("heading") is None:    # R-17: g'(0) = 0, + branch
                ratio = self.u1h * math.cos(psi1 - phib) / self.u2
                psi2 = phib + math.acos(max(-1.0, min(1.0, ratio)))
            else:
                psi2 = _num(vl2, "heading", f2)
            x0 = [r1[0], r1[1], r1[2], psi1, r2[0], r2[1], psi2]
        else:
            self.kappa = _num(cfg, "kappa", field, 1.0)
            x0 = [r1[0], r1[1], r1[2], psi1, phib]
        self._fwd = [np.array(x0, float)]
        self._bwd = [np.array(x0, float)]

    # -- dynamics ---------------------------------------------------------------------------
    def yaw_rate(self, t: float) -> tuple[float, float]:
        """VL1 yaw rate r1(t) (rad/s) and its derivative (rad/s^2)."""
        arg = self.freq * t + self.phase
        return (self.bias + self.amp * math.sin(arg), self.amp * self.freq * math.cos(arg))

    def _literal_r2(self, x: np.ndarray, r1: float) -> float:
        px, py = x[4] - x[0], x[5] - x[1]
        c1, s1, c2, s2 = math.cos(x[3]), math.sin(x[3]), math.cos(x[6]), math.sin(x[6])
        v1x, v1y = self.u1h * c1, self.u1h * s1
        pdx, pdy = self.u2 * c2 - v1x, self.u2 * s2 - v1y
        a1x, a1y = -self.u1h * r1 * s1, self.u1h * r1 * c1
        g = 0.5 * (px * px + py * py - self.D ** 2)
        gd = px * pdx + py * pdy
        den = self.u2 * (-px * s2 + py * c2)
        if abs(den) < 1e-12:
            raise DegenerateBaselineError("literal VS: p.n2 = 0, VL2 yaw rate (21) undefined")
        return (px * a1x + py * a1y - (pdx * pdx + pdy * pdy) - self.kb1 * gd - self.kb0 * g) / den

    def _rhs(self, t: float, x: np.ndarray) -> np.ndarray:
        r1, _ = self.yaw_rate(t)
        c1, s1 = math.cos(x[3]), math.sin(x[3])
        vz = self.u1 * math.sin(self.pitch)
        if self.kind == "literal":
            r2 = self._literal_r2(x, r1)
            return np.array([self.u1h * c1, self.u1h * s1, vz, r1,
                             self.u2 * math.cos(x[6]), self.u2 * math.sin(x[6]), r2])
        return np.array([self.u1h * c1, self.u1h * s1, vz, r1, self.kappa * r1])

    def _rk4(self, t: float, x: np.ndarray, h: float) -> np.ndarray:
        k1 = self._rhs(t, x)
        k2 = self._rhs(t + 0.5 * h, x + 0.5 * h * k1)
        k3 = self._rhs(t + 0.5 * h, x + 0.5 * h * k2)
        k4 = self._rhs(t + h, x + h * k3)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def _x(self, t: float) -> np.ndarray:
        """ODE state at time t (s)."""
        k = math.floor(t / self.H + 1e-9)
        table, sign = (self._fwd, 1) if k >= 0 else (self._bwd, -1)
        idx = k if k >= 0 else -k
        while len(table) <= idx:
            j = len(table) - 1
            table.append(self._rk4(sign * j * self.H, table[-1], sign * self.H))
        rem = t - k * self.H                   # from the grid point k*H (<= t) upward
        return table[idx] if abs(rem) < 1e-12 else self._rk4(k * self.H, table[idx], rem)

    # -- queries ----------------------------------------------------------------------------
    def state(self, t: float) -> VLState:
        """Exact positions, velocities and accelerations of VL1 and VL2 at t (s)."""
        x = self._x(float(t))
        r1v, r1d = self.yaw_rate(float(t))
        c1, s1 = math.cos(x[3]), math.sin(x[3])
        r1 = np.array(x[0:3])
        v1 = np.array([self.u1h * c1, self.u1h * s1, self.u1 * math.sin(self.pitch)])
        a1 = np.array([-self.u1h * r1v * s1, self.u1h * r1v * c1, 0.0])
        if self.kind == "literal":
            c2, s2 = math.cos(x[6]), math.sin(x[6])
            r2v = self._literal_r2(x, r1v)
            r2 = np.array([x[4], x[5], x[2]])
            v2 = np.array([self.u2 * c2, self.u2 * s2, v1[2]])
            a2 = np.array([-self.u2 * r2v * s2, self.u2 * r2v * c2, 0.0])
        else:
            cb, sb = math.cos(x[4]), math.sin(x[4])
            om, omd = self.kappa * r1v, self.kappa * r1d
            q, sq = np.array([cb, sb, 0.0]), np.array([-sb, cb, 0.0])
            r2 = r1 + self.D * q
            v2 = v1 + self.D * om * sq
            a2 = a1 + self.D * (omd * sq - om * om * q)
        return VLState(r1, v1, a1, r2, v2, a2)

    def poses(self, t: float) -> np.ndarray:
        """``(2, 7)`` poses of vl1, vl2 at t (s); orientation along each VL's velocity."""
        s = self.state(t)
        out = np.zeros((2, 7))
        for i, (r, v) in enumerate(((s.r1, s.v1), (s.r2, s.v2))):
            out[i, 0:3] = r
            h = math.hypot(v[0], v[1])
            yaw = math.atan2(v[1], v[0]) if h > 1e-12 else 0.0
            pitch = math.atan2(v[2], h) if self.dimension == 3 and (h > 1e-12) else 0.0
            out[i, 3:7] = euler_to_quat(0.0, -pitch, yaw)
        return out


# --------------------------------------------------------------------------------------------
# Control laws (spec §5)
# --------------------------------------------------------------------------------------------

def inv_speed(u: np.ndarray, eps: float) -> np.ndarray:
    """Clamped inverse ``sign+(u)/max(|u|, eps)`` (spec §5.5); eps = 0: exact 1/u (inf at 0)."""
    u = np.asarray(u, float)
    sgn = np.where(u < 0.0, -1.0, 1.0)
    with np.errstate(divide="ignore"):
        return sgn / np.maximum(np.abs(u), eps)


def law_cartesian_2d(pos: np.ndarray, psi: np.ndarray, u: np.ndarray, rd: np.ndarray,
                     vd: np.ndarray, ad: np.ndarray, k0: np.ndarray, k1: np.ndarray,
                     eps: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Law C (spec §5.2): forward acceleration a (m/s^2) and yaw rate r (rad/s), each ``(N,)``.

    ``w = r^d'' - K1 e' - K0 e``; ``a = t.w``, ``r = n.w inv_u(u)`` with t, n the body x, y axes.

    Args:
        pos: ``(N, 2)`` positions (m); psi, u: ``(N,)`` heading (rad) and forward speed (m/s).
        rd, vd, ad: ``(N, 2)`` desired position, velocity, acceleration.
        k0, k1: ``(2,)`` or ``(N, 2)`` positive gains (1/s^2, 1/s) per inertial axis.
        eps: clamp of the inverse speed (m/s), 0 = exact law.
    """
    t = np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    e = pos - rd
    ed = u[..., None] * t - vd
    w = ad - k1 * ed - k0 * e
    return np.sum(t * w, axis=-1), _cross2(t, w) * inv_speed(u, eps)


def law_polar_2d(pos: np.ndarray, psi: np.ndarray, u: np.ndarray, r1: np.ndarray,
                 v1: np.ndarray, a1: np.ndarray, phi_b: float, omega: float, omega_dot: float,
                 distance: np.ndarray, bearing: np.ndarray, k0: np.ndarray, k1: np.ndarray,
                 eps: float = 0.0, rho_min: float = 0.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Law P (spec §5.3, distance/bearing about VL1) in the closed form with beta1, beta2.

    Args:
        pos, psi, u: as :func:`law_cartesian_2d`.
        r1, v1, a1: ``(2,)`` VL1 position, velocity, acceleration.
        phi_b, omega, omega_dot: heading of frame B (rad) and its rates.
        distance, bearing: ``(N,)`` d_i (m), theta_i (rad).
        k0, k1: ``(2,)`` or ``(N, 2)`` gains [k_rho, k_phi] (1/s^2, 1/s).
        rho_min: where ``rho < rho_min`` (m) the law is singular; those vehicles get Law C
            instead (regular at VL1) and are flagged. rho_min = 0: no fallback (exact law).

    Returns:
        ``(a, r, degraded)``: ``(N,)`` acceleration, yaw rate and the bool fallback mask.
    """
    tv = np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    vel = u[..., None] * tv
    s, sd = pos - r1, vel - v1
    rho = np.linalg.norm(s, axis=-1)
    degraded = rho < max(rho_min, 1e-12)
    rho_s = np.where(degraded, 1.0, rho)
    rho_d = np.sum(s * sd, axis=-1) / rho_s
    phi_d = _cross2(s, sd) / rho_s ** 2
    e_rho = rho - distance
    e_phi = _wrap(np.arctan2(s[..., 1], s[..., 0]) - phi_b - bearing)
    k0, k1 = np.broadcast_to(k0, pos.shape), np.broadcast_to(k1, pos.shape)
    rho_dd = -k0[..., 0] * e_rho - k1[..., 0] * rho_d
    phi_dd = omega_dot - k0[..., 1] * e_phi - k1[..., 1] * (phi_d - omega)
    beta1 = rho_s * rho_dd - (np.sum(sd * sd, axis=-1) - rho_d ** 2) + s @ a1
    beta2 = rho_s ** 2 * (phi_dd + 2.0 * rho_d * phi_d / rho_s) + _cross2(s, a1)
    x = (beta1[..., None] * s + beta2[..., None] * _rot90(s)) / rho_s[..., None] ** 2
    a = np.sum(tv * x, axis=-1)
    r = _cross2(tv, x) * inv_speed(u, eps)
    if np.any(degraded):
        rd, vd, ad = desired_planar(r1, v1, a1, np.array([math.cos(phi_b), math.sin(phi_b)]),
                                    np.array([-math.sin(phi_b), math.cos(phi_b)]) * omega,
                                    np.array([-math.sin(phi_b), math.cos(phi_b)]) * omega_dot
                                    - np.array([math.cos(phi_b), math.sin(phi_b)]) * omega ** 2,
                                    distance, bearing)
        ac, rc = law_cartesian_2d(pos, psi, u, rd, vd, ad, k0, k1, eps)
        a, r = np.where(degraded, ac, a), np.where(degraded, rc, r)
    return a, r, degraded


def uuv_axes(theta: np.ndarray, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal ``(N, 3)`` columns of the UUV input matrix: c_hat, e_theta, e_psi (spec §5.4).

    ``A = [c_hat | u e_theta | u cos(theta) e_psi]``, so ``A^-1 w = [c.w, e_t.w/u, e_p.w/(u c_t)]``.
    """
    ct, st, cp, sp = np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    c = np.stack([ct * cp, ct * sp, st], axis=-1)
    et = np.stack([-st * cp, -st * sp, ct], axis=-1)
    ep = np.stack([-sp, cp, np.zeros_like(sp)], axis=-1)
    return c, et, ep


def law_uuv_3d(pos: np.ndarray, theta: np.ndarray, psi: np.ndarray, u: np.ndarray,
               rd: np.ndarray, vd: np.ndarray, ad: np.ndarray, k0: np.ndarray, k1: np.ndarray,
               eps: float = 0.0, cos_min: float = 0.05, pitch_limit: float = 1.3
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Feedback linearisation of the 3-D kinematic UUV (spec §5.4): ``E'' = -K E' - J E``.

    Args:
        pos: ``(N, 3)`` (m, z up); theta, psi, u: ``(N,)`` pitch (nose-up), yaw (rad), speed (m/s).
        rd, vd, ad: ``(N, 3)`` desired position, velocity, acceleration.
        k0, k1: J and K diagonals ``(3,)`` or ``(N, 3)``.
        eps: clamp of 1/u (m/s); cos_min: clamp of 1/cos(theta); pitch_limit: |theta| (rad)
            beyond which an outward pitch rate is cut to 0 (guards the theta = +-pi/2 singularity).

    Returns:
        ``(a, q, r, pitch_guard)``: ``(N,)`` u', theta', psi' and the bool mask of cut pitch rates.
    """
    c, et, ep = uuv_axes(theta, psi)
    e = pos - rd
    ed = u[..., None] * c - vd
    w = ad - k1 * ed - k0 * e
    iu = inv_speed(u, eps)
    a = np.sum(c * w, axis=-1)
    q = np.sum(et * w, axis=-1) * iu
    r = np.sum(ep * w, axis=-1) * iu / np.maximum(np.cos(theta), cos_min)
    guard = (np.abs(theta) >= pitch_limit) & (q * theta > 0.0)
    return a, np.where(guard, 0.0, q), r, guard


def lyapunov_certificate(k0: Sequence[float], k1: Sequence[float]) -> dict[str, Any]:
    """Lyapunov certificate of ``e'' + K1 e' + K0 e = 0`` (spec §5.2, §5.4).

    Solves ``H^T P + P H = -I`` for ``H = [[0, I], [-K0, -K1]]`` (Kronecker form, exact) and
    returns ``{"P", "lambda_min", "lambda_max", "rate" = 1/(2 lambda_max) (1/s),
    "overshoot" = sqrt(lambda_max/lambda_min)}``: ``|X(t)| <= overshoot |X(0)| exp(-rate t)``.

    Raises:
        ValueError: a gain is not positive.
    """
    k0, k1 = np.asarray(k0, float), np.asarray(k1, float)
    if np.any(k0 <= 0) or np.any(k1 <= 0) or k0.shape != k1.shape:
        raise ValueError("Lyapunov certificate needs positive K0, K1 of equal size")
    n = k0.size
    eye = np.eye(n)
    h = np.block([[np.zeros((n, n)), eye], [-np.diag(k0), -np.diag(k1)]])
    m = 2 * n
    lhs = np.kron(np.eye(m), h.T) + np.kron(h.T, np.eye(m))
    p = np.linalg.solve(lhs, -np.eye(m).reshape(-1)).reshape(m, m)
    p = 0.5 * (p + p.T)
    lam = np.linalg.eigvalsh(p)
    return {"P": p, "lambda_min": float(lam[0]), "lambda_max": float(lam[-1]),
            "rate": 1.0 / (2.0 * float(lam[-1])), "overshoot": math.sqrt(lam[-1] / lam[0])}


# --------------------------------------------------------------------------------------------
# Derivative estimation from the pose stream
# --------------------------------------------------------------------------------------------

class PolyDerivativeEstimator:
    """Fixed-lag polynomial fit of the last ``window`` samples; value and two derivatives.

    Samples ``(t_j, x_j)`` with x ``(k,)``; least-squares polynomial of degree
    ``min(order, n - 1)`` in the true sample times, evaluated at the newest sample. With
    ``window = order + 1`` it interpolates (the newest value is returned exactly). Fit weights
    are cached per pattern of sample spacing, so a uniform stream costs one matrix product.
    """

    def __init__(self, order: int = 3, window: int = 4) -> None:
        if order < 0 or window < order + 1:
            raise ValueError("PolyDerivativeEstimator: need 0 <= order < window")
        self.order, self.window = order, window
        self._t: list[float] = []
        self._x: list[np.ndarray] = []
        self._cache: dict[tuple, np.ndarray] = {}

    def reset(self) -> None:
        """Forget all samples."""
        self._t.clear()
        self._x.clear()

    def push(self, t: float, x: np.ndarray) -> None:
        """Add a sample; a repeated or older time replaces nothing and is ignored."""
        if self._t and t <= self._t[-1]:
            return
        self._t.append(float(t))
        self._x.append(np.asarray(x, float).copy())
        if len(self._t) > self.window:
            del self._t[0], self._x[0]

    def estimate(self, ahead: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, x', x'')`` of the fit at ``ahead`` s after the newest sample (units/s, /s^2)."""
        n = len(self._t)
        if n == 0:
            raise ValueError("PolyDerivativeEstimator: no samples")
        t = np.asarray(self._t)
        scale = (t[-1] - t[0]) / (n - 1) if n > 1 else 1.0
        tau = (t - t[-1]) / scale
        tau0 = ahead / scale
        key = tuple(np.round(tau, 9)) + (round(tau0, 9),)
        w = self._cache.get(key)
        if w is None:
            deg = min(self.order, n - 1)
            coef = np.linalg.pinv(np.vander(tau, deg + 1, increasing=True))  # (deg+1, n)
            j = np.arange(deg + 1, dtype=float)
            rows = np.stack([tau0 ** j,
                             j * tau0 ** np.maximum(j - 1, 0) / scale,
                             j * (j - 1) * tau0 ** np.maximum(j - 2, 0) / scale ** 2])
            w = rows @ coef                                                   # (3, n)
            if len(self._cache) < 64:
                self._cache[key] = w
        return tuple(w @ np.asarray(self._x))  # type: ignore[return-value]


# --------------------------------------------------------------------------------------------
# Follower controller
# --------------------------------------------------------------------------------------------

PARAMETERS: list[ParamSpec] = [
    ParamSpec("vehicle", "f1", "name of this follower"),
    ParamSpec("model", "unicycle", "vehicle model: unicycle (2-D USV with speed state) or uuv "
              "(3-D kinematic UUV)", choices=("unicycle", "uuv")),
    ParamSpec("law", "cartesian", "2-D law: cartesian (Law C, recommended) or polar (Law P, "
              "distance/bearing about VL1); uuv always uses cartesian",
              choices=("cartesian", "polar")),
    ParamSpec("dt", 0.01, "control step, equal to the world step (s)", min=1e-5, max=1.0),
    ParamSpec("initial_speed", 0.0, "forward speed at the first step (m/s), start of the "
              "dead-reckoned speed state", min=-100.0, max=100.0),
    ParamSpec("spec.distance", 10.0, "d_i: distance of the slot from VL1 (m)", min=0.0, max=1e4),
    ParamSpec("spec.bearing", 0.0, "theta_i: angle of the slot CCW from the VL1->VL2 direction "
              "(rad)", min=-math.pi, max=math.pi),
    ParamSpec("spec.elevation", 0.0, "alpha_i: elevation of the slot in the level frame (rad, 3-D)",
              min=-math.pi / 2, max=math.pi / 2),
    ParamSpec("gains.k0", [0.25, 0.25, 0.25], "K0 (J) diagonal: x, y, z (Law P: rho, phi, -) "
              "(1/s^2)", min=1e-6, max=1e4, length=3),
    ParamSpec("gains.k1", [1.0, 1.0, 1.0], "K1 (K) diagonal: x, y, z (Law P: rho, phi, -) (1/s)",
              min=1e-6, max=1e4, length=3),
    ParamSpec("inverse_eps", 0.2, "clamp of the inverse speed 1/max(|u|, eps) (m/s); exact "
              "wherever |u| >= eps", min=1e-3, max=10.0),
    ParamSpec("polar.rho_min", 0.5, "Law P: below this distance from VL1 (m) use Law C",
              min=1e-6, max=1e3),
    ParamSpec("limits.acceleration", 0.0, "|a| limit (m/s^2), 0 = none", min=0.0, max=1e6),
    ParamSpec("limits.yaw_rate", 0.0, "|psi'| limit (rad/s), 0 = none", min=0.0, max=1e6),
    ParamSpec("limits.pitch_rate", 0.0, "|theta'| limit (rad/s, uuv), 0 = none", min=0.0, max=1e6),
    ParamSpec("limits.pitch", 1.3, "uuv: |theta| (rad) beyond which outward pitch rate is cut",
              min=0.1, max=1.5),
    ParamSpec("limits.cos_min", 0.05, "uuv: clamp of cos(theta) in 1/cos(theta)", min=1e-3,
              max=1.0),
    ParamSpec("midpoint", True, "evaluate the law at the middle of the held step (second-order "
              "compensation of the zero-order hold)"),
    ParamSpec("estimator.order", 3, "degree of the VL pose-stream polynomial fit", min=1, max=5),
    ParamSpec("estimator.window", 4, "samples in the VL pose-stream fit (>= order + 1)",
              min=2, max=50),
]
# collision-avoidance safety filter (formation_ctrl.safety), declared by every VL follower
PARAMETERS += SAFETY_PARAMETERS
_SPECS = {s.name: s for s in PARAMETERS}
RUNTIME_PARAMETERS = frozenset({"spec.distance", "spec.bearing", "spec.elevation", "gains.k0",
                                "gains.k1", "inverse_eps", "polar.rho_min", "limits.acceleration",
                                "limits.yaw_rate", "limits.pitch_rate", "limits.pitch",
                                "limits.cos_min"})
_SHARED = ("model", "law", "dt", "inverse_eps", "polar.rho_min", "limits.acceleration",
           "limits.yaw_rate", "limits.pitch_rate", "limits.pitch", "limits.cos_min",
           "estimator.order", "estimator.window", "midpoint")


def _check(params: Mapping[str, Any]) -> dict[str, Any]:
    p = validate_params(PARAMETERS, params)
    if p["estimator.window"] < p["estimator.order"] + 1:
        raise ParameterError("parameter 'estimator.window': must be >= estimator.order + 1")
    if p["law"] == "polar" and p["model"] == "unicycle" and p["spec.distance"] <= 0.0:
        raise ParameterError("parameter 'spec.distance': Law P needs d > 0 (the goal rho = 0 is "
                             "singular); use law cartesian for a slot on VL1")
    return p


class VirtualLeaderController:
    """Virtual-leader followers, one or a batch of N sharing the same VL pose stream.

    ``step(t, reference_poses (2, 7), own_pose (7,) | (N, 7)) -> (6,) | (N, 6)``: one batched
    evaluation for all vehicles (the offline simulator uses a batch of all followers; a ROS
    follower a batch of one). Per vehicle: d, theta, alpha, gains, initial speed. Shared (must be
    equal): model, law, dt, estimator, clamps and limits. See the module docstring for the
    estimator, speed dead reckoning and the wire format.

    Args:
        params: one flat parameter dict (:data:`PARAMETERS`) or a list of them.
        exact_reference: offline/tests only: object with ``state(t) -> VLState`` giving exact VL
            derivatives instead of the pose-stream estimate.
    """

    def __init__(self, params: Mapping[str, Any] | Sequence[Mapping[str, Any]], *,
                 exact_reference: Any = None) -> None:
        plist = [params] if isinstance(params, Mapping) else list(params)
        if not plist:
            raise ParameterError("VirtualLeaderController: no vehicles")
        self._p = [_check(p) for p in plist]
        for key in _SHARED:
            if any(p[key] != self._p[0][key] for p in self._p):
                raise ParameterError(f"parameter '{key}': must be equal for a batch")
        self.single = isinstance(params, Mapping)
        self.n = len(self._p)
        self.names = [p["vehicle"] for p in self._p]
        self._exact = exact_reference
        c = self._p[0]
        self.dim = 3 if c["model"] == "uuv" else 2
        self.dt = c["dt"]
        self._est = PolyDerivativeEstimator(c["estimator.order"], c["estimator.window"])
        self.u = np.array([p["initial_speed"] for p in self._p])
        self._u0 = self.u.copy()                # speed at the start of the last step
        self._apply()
        self._missed = 0
        self._prev = np.zeros((self.n, 3))     # last (a, theta', psi') for the mid-step prediction
        self._last: dict[str, Any] = {}

    # -- parameters -------------------------------------------------------------------------
    def _apply(self) -> None:
        c = self._p[0]
        self.law = "cartesian" if self.dim == 3 else c["law"]
        self.d = np.array([p["spec.distance"] for p in self._p])
        self.theta = np.array([p["spec.bearing"] for p in self._p])
        self.alpha = np.array([p["spec.elevation"] if self.dim == 3 else 0.0 for p in self._p])
        self.k0 = np.array([p["gains.k0"][:self.dim] for p in self._p])
        self.k1 = np.array([p["gains.k1"][:self.dim] for p in self._p])
        self.offsets = slot_offsets(self.d, self.theta, self.alpha)

    @property
    def params(self) -> dict[str, Any] | list[dict[str, Any]]:
        """Current validated parameters (a dict for a single controller)."""
        return dict(self._p[0]) if self.single else [dict(p) for p in self._p]

    def update_params(self, changed: Mapping[str, Any], index: int = 0) -> None:
        """Runtime change (e.g. reshape: ``spec.distance``, ``spec.bearing``) of vehicle ``index``.

        Everything is validated first; on any error nothing changes.

        Raises:
            ParameterError: unknown, non-runtime or invalid parameter.
        """
        bad = sorted(set(changed) - RUNTIME_PARAMETERS)
        if bad:
            raise ParameterError(f"parameter(s) {', '.join(bad)} cannot change at runtime; "
                                 f"runtime: {', '.join(sorted(RUNTIME_PARAMETERS))}")
        new = [dict(p) for p in self._p]
        shared = [k for k in changed if k in _SHARED]
        for i, p in enumerate(new):
            if i == index:
                p.update(changed)
            else:
                p.update({k: changed[k] for k in shared})
        checked = [_check(p) for p in new]
        self._p = checked
        self._apply()

    # -- control ----------------------------------------------------------------------------
    def _reference(self, t: float, ref: np.ndarray, ahead: float) -> tuple[np.ndarray, ...]:
        """VL1 position/vel/acc and baseline p with derivatives at t + ahead, ``(3,)`` each."""
        if self._exact is not None:
            s = self._exact.state(t + ahead)
            out = [s.r1, s.v1, s.a1, s.r2 - s.r1, s.v2 - s.v1, s.a2 - s.a1]
        else:
            r1, r2 = ref[0, 0:3], ref[1, 0:3]
            self._est.push(t, np.concatenate([r1, r2 - r1]))
            x, xd, xdd = self._est.estimate(ahead)
            out = [x[0:3], xd[0:3], xdd[0:3], x[3:6], xd[3:6], xdd[3:6]]
        if self.dim == 2:
            out = [np.array([v[0], v[1], 0.0]) for v in out]
        return tuple(out)

    def _own_state(self, own: np.ndarray, h: float) -> tuple[np.ndarray, ...]:
        """Position ``(N, 3)``, pitch, yaw, speed ``(N,)`` now, predicted h s ahead with the
        previous held command (second-order Taylor; h = 0: the measured state)."""
        euler = quat_to_euler(own[:, 3:7])
        pos, psi = own[:, 0:3].copy(), euler[:, 2]
        theta = -euler[:, 1] if self.dim == 3 else np.zeros(self.n)
        u = self.u
        if h == 0.0:
            return pos, theta, psi, u
        a, q, r = self._prev.T
        c, et, ep = uuv_axes(theta, psi)
        acc = a[:, None] * c + (u * q)[:, None] * et + (u * np.cos(theta) * r)[:, None] * ep
        pos = pos + u[:, None] * c * h + 0.5 * acc * h * h
        if self.dim == 2:
            pos[:, 2] = 0.0
        return pos, theta + q * h, psi + r * h, u + a * h

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray) -> np.ndarray:
        """Body-twist command(s) held over [t, t + dt]; see the class docstring.

        With ``midpoint`` (default) the law is evaluated at t + dt/2: the VL state from the
        fit extrapolated half a step (or the exact state there), the own state predicted with
        the previous command, and (a, r) chosen so that the inertial acceleration *at mid-step*
        equals the law's. This removes the O(dt) lag of the zero-order hold (steady-state error
        ~ dt/(2 k0) |d/dt of the slot acceleration|, 2.5e-3 m for the literal VS at dt = 0.01 s).
        """
        ref = np.asarray(reference_poses, float)
        own = np.atleast_2d(np.asarray(own_pose, float))
        if ref.shape != (2, 7) or own.shape != (self.n, 7) or not (
                np.all(np.isfinite(ref)) and np.all(np.isfinite(own))):
            return self._reject("reference/own pose missing or not finite")
        p_now = ref[1, 0:3] - ref[0, 0:3]
        if math.hypot(p_now[0], p_now[1]) < MIN_BASELINE:
            return self._reject("VL1 = VL2 (or vertical baseline): frame B undefined")
        c = self._p[0]
        h = 0.5 * self.dt if c["midpoint"] else 0.0
        r1, v1, a1, p, pd, pdd = self._reference(float(t), ref, h)
        rd, vd, ad = desired_spatial(r1, v1, a1, p, pd, pdd, self.offsets)
        pos, theta, psi, u = self._own_state(own, h)
        eps = c["inverse_eps"]
        degraded = np.zeros(self.n, bool)
        guard = np.zeros(self.n, bool)
        q = np.zeros(self.n)
        if self.dim == 3:
            a, q, r, guard = law_uuv_3d(pos, theta, psi, u, rd, vd, ad, self.k0, self.k1, eps,
                                        c["limits.cos_min"], c["limits.pitch"])
        elif self.law == "polar":
            phi_b, om, omd = angle_rates(p[:2], pd[:2], pdd[:2])
            a, r, degraded = law_polar_2d(pos[:, :2], psi, u, r1[:2], v1[:2], a1[:2],
                                          float(phi_b), float(om), float(omd), self.d,
                                          self.theta, self.k0, self.k1, eps, c["polar.rho_min"])
        else:
            a, r = law_cartesian_2d(pos[:, :2], psi, u, rd[:, :2], vd[:, :2], ad[:, :2],
                                    self.k0, self.k1, eps)
        a, a_sat = _limit(a, c["limits.acceleration"])
        r, r_sat = _limit(r, c["limits.yaw_rate"])
        q, _ = _limit(q, c["limits.pitch_rate"])
        self._prev = np.stack([a, q, r], axis=-1)
        # twist: body rates of the Euler rates at the *current* pitch (what the world inverts)
        _, theta_now, psi_now, u_now = self._own_state(own, 0.0)
        u_cmd = u_now + a * self.dt
        cmd = np.zeros((self.n, 6))
        cmd[:, 0] = u_cmd
        cmd[:, 3] = r * np.sin(theta_now)
        cmd[:, 4] = -q
        cmd[:, 5] = r * np.cos(theta_now)
        self._u0 = u_now.copy()
        self.u = u_cmd
        # status at time t from the measured poses (the slot needs no derivative)
        r1_now, pos_now = ref[0, 0:3].copy(), own[:, 0:3].copy()
        if self.dim == 2:
            r1_now[2] = p_now[2] = 0.0
            pos_now[:, 2] = 0.0
        rd_now = r1_now + self.offsets @ level_frame(p_now).T
        err = pos_now[:, :self.dim] - rd_now[:, :self.dim]
        meas = measured_spec(r1_now, p_now, pos_now)
        ferr = err if self.law == "cartesian" else np.stack(
            [meas[:, 0] - self.d, _wrap(meas[:, 1] - self.theta)], axis=-1)
        _, om, omd = angle_rates(p[:2], pd[:2], pdd[:2])
        self._last = dict(t=t, ok=True, err=err, ferr=ferr, meas=meas, u_cmd=u_cmd, psi=psi_now,
                          r=r, a=a, r_sat=r_sat, a_sat=a_sat, degraded=degraded, guard=guard,
                          omega=np.array([float(om), float(omd)]), reason="")
        return cmd[0] if self.single else cmd

    def override_command(self, a: np.ndarray, r: np.ndarray,
                         mask: np.ndarray | None = None) -> None:
        """Replace the last step's (a, r) of the vehicles in ``mask`` (default all) by the
        command actually applied (e.g. after a safety filter, 2-D): the dead-reckoned speed,
        the mid-step prediction and the status ``commanded_*`` follow it."""
        a = np.broadcast_to(np.asarray(a, float), (self.n,))
        r = np.broadcast_to(np.asarray(r, float), (self.n,))
        m = np.ones(self.n, bool) if mask is None else np.asarray(mask, bool)
        self.u = np.where(m, self._u0 + a * self.dt, self.u)
        self._prev[:, 0] = np.where(m, a, self._prev[:, 0])
        self._prev[:, 2] = np.where(m, r, self._prev[:, 2])
        if "u_cmd" in self._last and self._last.get("ok", True):
            self._last = dict(self._last, u_cmd=self.u.copy(),
                              a=np.where(m, a, self._last["a"]), r=np.where(m, r, self._last["r"]))

    def _reject(self, reason: str) -> np.ndarray:
        """Ignore this input: hold the speed, no turning; count it."""
        self._missed += 1
        self._u0 = np.array(self.u, float).copy()
        cmd = np.zeros((self.n, 6))
        cmd[:, 0] = self.u
        self._prev = np.zeros((self.n, 3))
        self._last = dict(self._last, ok=False, reason=reason)
        return cmd[0] if self.single else cmd

    # -- status -----------------------------------------------------------------------------
    def statuses(self) -> list[dict[str, Any]]:
        """FollowerStatus fields of every vehicle for the last step."""
        out = []
        last = self._last
        for i, p in enumerate(self._p):
            spec = {"kind": 1, "reference": "vl1,vl2", "distance": float(self.d[i]),
                    "bearing": float(self.theta[i]), "elevation": float(self.alpha[i]),
                    "offset": [0.0, 0.0, 0.0]}
            st: dict[str, Any] = {"vehicle": p["vehicle"],
                                  "controller": f"virtual_leader/{self.law}",
                                  "commanded": spec, "desired": dict(spec),
                                  "missed_inputs": self._missed,
                                  "input_rejected": not last.get("ok", True)}
            if "err" in last:
                meas = last["meas"][i]
                st.update({
                    "measured": dict(spec, distance=float(meas[0]), bearing=float(meas[1]),
                                     elevation=float(meas[2]) if self.dim == 3 else 0.0),
                    "formation_error": [float(v) for v in last["ferr"][i]],
                    "position_error": float(np.linalg.norm(last["err"][i])),
                    "leader_term_estimate": [float(v) for v in last["omega"]],
                    "leader_term_true": [math.nan, math.nan],
                    "adaptive_gain": 0.0,
                    "commanded_speed": float(last["u_cmd"][i]),
                    "commanded_heading": float(_wrap(last["psi"][i] + last["r"][i] * self.dt)),
                    "commanded_yaw_rate": float(last["r"][i]),
                    "commanded_acceleration": float(last["a"][i]),
                    "commanded_steering": 0.0,
                    "yaw_rate_saturated": bool(last["r_sat"][i]),
                    "speed_saturated": bool(last["a_sat"][i]),
                    "distance_clamped": bool(last["degraded"][i]),
                })
            out.append(st)
        return out

    def status_arrays(self) -> dict[str, np.ndarray]:
        """``status.<field>[.<sub>]`` arrays ``(N, ...)`` of the numeric status fields (the
        vectorized form of :meth:`statuses`, for ``sim_world.offline``'s batched path)."""
        n, last = self.n, self._last
        nan = np.full(n, np.nan)
        out: dict[str, np.ndarray] = {}
        meas = last.get("meas", np.full((n, 3), np.nan))
        for name in ("commanded", "desired", "measured"):
            src = meas if name == "measured" else np.stack([self.d, self.theta, self.alpha], -1)
            out[f"status.{name}.kind"] = np.ones(n, dtype=int)
            out[f"status.{name}.distance"] = src[:, 0].copy()
            out[f"status.{name}.bearing"] = src[:, 1].copy()
            out[f"status.{name}.elevation"] = src[:, 2].copy() if self.dim == 3 else np.zeros(n)
            out[f"status.{name}.offset"] = np.zeros((n, 3))
        width = self.dim if self.law == "cartesian" else 2
        err = last.get("err", np.full((n, self.dim), np.nan))
        om = last.get("omega", np.full(2, np.nan))
        false = np.zeros(n, bool)
        out.update({
            "status.formation_error": np.array(last.get("ferr", np.full((n, width), np.nan))),
            "status.position_error": np.linalg.norm(err, axis=-1),
            "status.leader_term_estimate": np.tile(om, (n, 1)),
            "status.leader_term_true": np.full((n, 2), np.nan),
            "status.adaptive_gain": np.zeros(n),
            "status.commanded_speed": np.array(last.get("u_cmd", nan)),
            "status.commanded_heading": _wrap(np.array(last.get("psi", nan))
                                              + np.array(last.get("r", nan)) * self.dt),
            "status.commanded_yaw_rate": np.array(last.get("r", nan)),
            "status.commanded_acceleration": np.array(last.get("a", nan)),
            "status.commanded_steering": np.zeros(n),
            "status.speed_saturated": np.array(last.get("a_sat", false)),
            "status.yaw_rate_saturated": np.array(last.get("r_sat", false)),
            "status.distance_clamped": np.array(last.get("degraded", false)),
            "status.input_rejected": np.full(n, not last.get("ok", True)),
            "status.missed_inputs": np.full(n, self._missed),
        })
        return out

    def status(self) -> dict[str, Any]:
        """FollowerStatus fields of the (first) vehicle for the last step."""
        return self.statuses()[0]

    def slots(self) -> np.ndarray:
        """``(N, 3)`` slot coordinates b_i in frame B (m)."""
        return self.offsets.copy()


def _limit(x: np.ndarray, lim: float) -> tuple[np.ndarray, np.ndarray]:
    if lim <= 0.0:
        return x, np.zeros(x.shape, bool)
    return np.clip(x, -lim, lim), np.abs(x) > lim


def controller_from_params(params: Mapping[str, Any]
                           ) -> VirtualLeaderController | SafeController:
    """The single-vehicle controller of a ROS follower from its flat parameters; wrapped in the
    collision-avoidance :class:`~formation_ctrl.safety.SafeController` (``needs_neighbors``)
    when ``safety.enabled`` is true."""
    return wrap_safety(VirtualLeaderController(dict(params)), params)


def batch_from_params(params_list: Sequence[Mapping[str, Any]], *,
                      exact_reference: Any = None) -> VirtualLeaderController | SafeController:
    """One batched controller for many followers (offline; identical math to N singles),
    safety-wrapped like :func:`controller_from_params`."""
    return wrap_safety(VirtualLeaderController(list(params_list),
                                               exact_reference=exact_reference), list(params_list))
