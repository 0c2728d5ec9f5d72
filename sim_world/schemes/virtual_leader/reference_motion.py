"""Reference motions of the simulated world: the virtual leaders of the virtual-leader scheme
(seed 001; spec VIRTUAL_LEADER_FORMATION §6), data-driven reference generators.

Simulator side: the world builder serves it as the run's ``reference_source`` and the
virtual-leaders node publishes its poses; a controller may be handed one as its test-only
``exact_reference`` (it then reads :meth:`VirtualLeaderMotion.state`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from formation_ctrl.geometry import MIN_BASELINE, DegenerateBaselineError
from formation_ctrl.pose import euler_to_quat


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
    """Motion of VL1 and VL2 (spec §6), a :class:`sim_world.setup.ReferenceSource`.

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
        self._fwd = [tuple(float(v) for v in x0)]
        self._bwd = [tuple(float(v) for v in x0)]

    # -- dynamics ---------------------------------------------------------------------------
    def yaw_rate(self, t: float) -> tuple[float, float]:
        """VL1 yaw rate r1(t) (rad/s) and its derivative (rad/s^2)."""
        arg = self.freq * t + self.phase
        return (self.bias + self.amp * math.sin(arg), self.amp * self.freq * math.cos(arg))

    def _literal_r2(self, x: tuple[float, ...], r1: float) -> float:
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

    def _rhs(self, t: float, x: tuple[float, ...]) -> tuple[float, ...]:
        r1, _ = self.yaw_rate(t)
        c1, s1 = math.cos(x[3]), math.sin(x[3])
        vz = self.u1 * math.sin(self.pitch)
        if self.kind == "literal":
            r2 = self._literal_r2(x, r1)
            return (self.u1h * c1, self.u1h * s1, vz, r1,
                    self.u2 * math.cos(x[6]), self.u2 * math.sin(x[6]), r2)
        return (self.u1h * c1, self.u1h * s1, vz, r1, self.kappa * r1)

    def _rk4(self, t: float, x: tuple[float, ...], h: float) -> tuple[float, ...]:
        """One RK4 step of the state (floats: a state has 5 or 7 components, where numpy's
        per-call cost exceeded the arithmetic; the same operations in the same order)."""
        hh = 0.5 * h
        k1 = self._rhs(t, x)
        k2 = self._rhs(t + hh, tuple(a + hh * b for a, b in zip(x, k1)))
        k3 = self._rhs(t + hh, tuple(a + hh * b for a, b in zip(x, k2)))
        k4 = self._rhs(t + h, tuple(a + h * b for a, b in zip(x, k3)))
        h6 = h / 6.0
        return tuple(a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                     for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4))

    def _x(self, t: float) -> tuple[float, ...]:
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
