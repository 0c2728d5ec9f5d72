"""Monte-Carlo evaluation of a scenario: N randomized variants run offline (ROS-free).

Randomization (one variant per run; every draw documented, reproducible from ``seed``):

==========================  =====================================================================
``initial_pose``            ``position_std`` (m): Gaussian N(0, s^2) added to each follower's
                            initial x and y (scenario terms: leader axes at t_start);
                            ``heading_std`` (rad): Gaussian added to each follower's initial yaw
                            (``at_leader`` headings are re-aimed from the perturbed position
                            first).
``maneuver``                ``acceleration_scale`` [lo, hi]: uniform factor on *all* surge-
                            acceleration pulse values of the leader; ``steering_scale`` [lo, hi]:
                            uniform factor on all steering-rate pulse values. One factor per
                            profile keeps the maneuver's shape (the steering pulses still sum to
                            a straight final course).
``sensor_noise``            ``position_std`` (m), ``yaw_std`` (rad): white Gaussian noise on every
                            pose a controller receives (its own and each reference vehicle),
                            drawn independently per follower, per observed vehicle and per step
                            (each follower has its own sensor). Position on x, y; yaw as a
                            rotation about the map z axis of the pose quaternion. Virtual
                            references (``Setup.reference_source``) are computed, not sensed:
                            no noise on them.
``delay``                   ``steps`` [lo, hi]: integer uniform (inclusive) per run; at step k the
                            controllers see the (noisy) measurement of step max(k - D, 0); the
                            controller clock t is not delayed.
``model``                   ``yaw_rate_lag`` [lo, hi] (s): uniform per run; follower yaw rate
                            follows the command through a first-order lag T (T = 0: the ideal
                            unicycle). ``cornering_stiffness_scale`` [lo, hi]: uniform factor
                            on both axle cornering stiffnesses of the leader's tyres.
==========================  =====================================================================

Run i draws its variant from ``numpy.random.default_rng([seed, i])`` in a fixed order and its
sensor noise from ``default_rng([seed, i, 1])``, so run i is the same for every N and for the
batched and the looped execution.

Execution:

* ``nn_leader_follower``: :func:`run_batched` steps all runs at once: one
  :class:`~formation_ctrl.schemes.nn_leader_follower.controller.NNAdaptiveBatch` of batch N x n_followers, the follower
  unicycle arcs vectorized, the leader trajectories precomputed per distinct (maneuver,
  stiffness) variant with an RK4 vectorized across them (:func:`simulate_leader_batch`; the
  nominal one is the scheme's own cached trajectory). :func:`run_batched_parallel` splits the
  runs over processes (fork), each a batch; same numbers.
* any scheme: :func:`run_looped` builds each variant's Setup and calls
  :func:`sim_world.offline.run_offline` (noise and delay wrap the controllers; initial pose and
  maneuver randomization need a per-scheme hook, see :data:`SCHEME_HOOKS`).

Metrics per run (:func:`run_metrics`, from :mod:`formation_ctrl.evaluation.metrics`): ``settle_time`` (s, worst
follower error stays < ``settle_threshold`` from then on, t >= 0; NaN = never), ``steady_error``
(m, max worst-follower error for t > ``t_steady``, default: the last 40 % of the run),
``min_pair_distance`` (m, between any two world vehicles over the whole run),
``effort_accel`` (m^2/s^3, mean over followers of the integral of du_cmd/dt squared for
t >= 0; command twist vx), ``effort_yaw`` (rad/s, mean |r_cmd| (twist wz) over followers and
t >= 0), ``flip_steps`` (heading-flip alarm count), and ``failed`` = non-finite state or
command, or any heading flip, or steady error > ``fail_error`` (or NaN).
The position error of ``nn_leader_follower`` is the true one (spec §12, truth poses); other
schemes use their controllers' ``status.position_error`` (what the controller computes).
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import yaml

from formation_ctrl.geometry import unicycle_arc
from formation_ctrl.schemes.nn_leader_follower.controller import NNAdaptiveBatch
from formation_ctrl.pose import from_planar, planar
from formation_ctrl.evaluation import metrics as M
from sim_world.leader_model import _profile, leader_config, peak_lateral_forces
from sim_world.offline import run_offline
from sim_world.scheme import Setup
from sim_world.vehicles import PlanarWorld

Progress = Callable[[int], None]
"""Called with the number of units (time steps or runs) just completed."""


class MCConfigError(ValueError):
    """Invalid Monte-Carlo configuration; the message names the source and the field."""


# --------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------

@dataclass
class MCConfig:
    """Randomization and metric settings (see the module docstring for the distributions)."""

    runs: int = 100
    seed: int = 0
    position_std: float = 0.5                 # m, initial follower x/y
    heading_std: float = 0.02                 # rad, initial follower yaw
    acceleration_scale: tuple[float, float] = (0.8, 1.2)
    steering_scale: tuple[float, float] = (0.8, 1.2)
    noise_position_std: float = 0.01          # m
    noise_yaw_std: float = 0.002              # rad
    delay_steps: tuple[int, int] = (0, 1)     # steps of dt
    yaw_rate_lag: tuple[float, float] = (0.0, 0.01)            # s
    cornering_stiffness_scale: tuple[float, float] = (0.9, 1.1)
    settle_threshold: float = 0.1             # m
    t_steady: float | None = None             # s; None: last 40 % of [max(t_start, 0), t_end]
    fail_error: float = 5.0                   # m
    explicit: frozenset = field(default_factory=frozenset)     # fields set by the user

    def randomized(self) -> dict[str, bool]:
        """Which randomizations are active (non-degenerate)."""
        return {"initial_pose": self.position_std > 0 or self.heading_std > 0,
                "maneuver": _wide(self.acceleration_scale, 1.0) or _wide(self.steering_scale, 1.0),
                "sensor_noise": self.noise_position_std > 0 or self.noise_yaw_std > 0,
                "delay": self.delay_steps != (0, 0),
                "model": _wide(self.yaw_rate_lag, 0.0)
                or _wide(self.cornering_stiffness_scale, 1.0)}

    def as_dict(self) -> dict[str, Any]:
        """The YAML/JSON layout of this configuration."""
        return {"runs": self.runs, "seed": self.seed,
                "initial_pose": {"position_std": self.position_std,
                                 "heading_std": self.heading_std},
                "maneuver": {"acceleration_scale": list(self.acceleration_scale),
                             "steering_scale": list(self.steering_scale)},
                "sensor_noise": {"position_std": self.noise_position_std,
                                 "yaw_std": self.noise_yaw_std},
                "delay": {"steps": list(self.delay_steps)},
                "model": {"yaw_rate_lag": list(self.yaw_rate_lag),
                          "cornering_stiffness_scale": list(self.cornering_stiffness_scale)},
                "metrics": {"settle_threshold": self.settle_threshold,
                            "t_steady": self.t_steady, "fail_error": self.fail_error}}


def _wide(rng: tuple, nominal: float) -> bool:
    return not (rng[0] == nominal and rng[1] == nominal)


# YAML path -> (MCConfig field, kind, check, meaning)
_FIELDS: dict[str, tuple[str, str, Callable[[Any], bool], str]] = {
    "runs": ("runs", "int", lambda v: v >= 1, "number of runs, >= 1"),
    "seed": ("seed", "int", lambda v: v >= 0, "non-negative integer"),
    "initial_pose.position_std": ("position_std", "float", lambda v: v >= 0, "m, >= 0"),
    "initial_pose.heading_std": ("heading_std", "float", lambda v: v >= 0, "rad, >= 0"),
    "maneuver.acceleration_scale": ("acceleration_scale", "range",
                                    lambda v: 0 <= v[0] <= v[1], "[lo, hi], 0 <= lo <= hi"),
    "maneuver.steering_scale": ("steering_scale", "range", lambda v: 0 <= v[0] <= v[1],
                                "[lo, hi], 0 <= lo <= hi"),
    "sensor_noise.position_std": ("noise_position_std", "float", lambda v: v >= 0, "m, >= 0"),
    "sensor_noise.yaw_std": ("noise_yaw_std", "float", lambda v: v >= 0, "rad, >= 0"),
    "delay.steps": ("delay_steps", "irange", lambda v: 0 <= v[0] <= v[1] <= 1000,
                    "[lo, hi] integer steps, 0 <= lo <= hi <= 1000"),
    "model.yaw_rate_lag": ("yaw_rate_lag", "range", lambda v: 0 <= v[0] <= v[1] <= 10,
                           "[lo, hi] s, 0 <= lo <= hi <= 10"),
    "model.cornering_stiffness_scale": ("cornering_stiffness_scale", "range",
                                        lambda v: 0 < v[0] <= v[1], "[lo, hi], 0 < lo <= hi"),
    "metrics.settle_threshold": ("settle_threshold", "float", lambda v: v > 0, "m, > 0"),
    "metrics.t_steady": ("t_steady", "optfloat", lambda v: True, "s, or null for the last "
                         "40 % of the run"),
    "metrics.fail_error": ("fail_error", "float", lambda v: v > 0, "m, > 0"),
}


def _convert(value: Any, kind: str) -> Any:
    num = (int, float)
    if kind == "optfloat":
        return None if value is None else _convert(value, "float")
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError
        return int(value)
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, num) or not math.isfinite(value):
            raise TypeError
        return float(value)
    if isinstance(value, num) and not isinstance(value, bool):
        value = [value, value]  # a single number: fixed value
    if (not isinstance(value, (list, tuple)) or len(value) != 2
            or any(isinstance(v, bool) or not isinstance(v, num) or not math.isfinite(v)
                   for v in value)):
        raise TypeError
    if kind == "irange":
        if any(float(v) != int(v) for v in value):
            raise TypeError
        return (int(value[0]), int(value[1]))
    return (float(value[0]), float(value[1]))


def config_from_dict(data: Mapping[str, Any] | None, source: str = "<config>",
                     base: MCConfig | None = None) -> MCConfig:
    """An :class:`MCConfig` from the YAML layout of :meth:`MCConfig.as_dict` (missing fields
    keep ``base``'s values, default :class:`MCConfig`).

    Raises:
        MCConfigError: ``"<source>: field 'a.b': problem"``.
    """
    cfg = dataclasses.replace(base or MCConfig())
    if data is None:
        return cfg
    if not isinstance(data, Mapping):
        raise MCConfigError(f"{source}: expected a mapping of sections")
    sections = {p.split(".")[0] for p in _FIELDS if "." in p}
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if key in sections:
            if not isinstance(value, Mapping):
                raise MCConfigError(f"{source}: field '{key}': expected a mapping")
            for sub, v in value.items():
                flat[f"{key}.{sub}"] = v
        else:
            flat[str(key)] = value
    explicit = set(cfg.explicit)
    for path, value in flat.items():
        if path not in _FIELDS:
            raise MCConfigError(f"{source}: field '{path}': unknown; known: {', '.join(_FIELDS)}")
        attr, kind, check, meaning = _FIELDS[path]
        try:
            conv = _convert(value, kind)
            ok = check(conv)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise MCConfigError(f"{source}: field '{path}': invalid value {value!r} ({meaning})")
        setattr(cfg, attr, conv)
        explicit.add(attr)
    cfg.explicit = frozenset(explicit)
    return cfg


def load_config(path: str | Path, base: MCConfig | None = None) -> MCConfig:
    """Read a YAML configuration file (see :func:`config_from_dict`)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as err:
        raise MCConfigError(f"{p}: cannot read: {err.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f"{p}:{mark.line + 1}" if mark is not None else str(p)
        raise MCConfigError(f"{where}: not valid YAML: {getattr(err, 'problem', err)}") from None
    return config_from_dict(data, str(p), base)


def zero_config(runs: int = 1, seed: int = 0) -> MCConfig:
    """A configuration without any randomization (every run = the nominal scenario)."""
    return MCConfig(runs=runs, seed=seed, position_std=0.0, heading_std=0.0,
                    acceleration_scale=(1.0, 1.0), steering_scale=(1.0, 1.0),
                    noise_position_std=0.0, noise_yaw_std=0.0, delay_steps=(0, 0),
                    yaw_rate_lag=(0.0, 0.0), cornering_stiffness_scale=(1.0, 1.0))


# --------------------------------------------------------------------------------------------
# variants
# --------------------------------------------------------------------------------------------

@dataclass
class Variants:
    """Per-run draws (leading axis = run index)."""

    seed: int
    position_offset: np.ndarray   # (N, n_f, 2) m, added to the initial x, y (leader axes)
    heading_offset: np.ndarray    # (N, n_f) rad
    acceleration_scale: np.ndarray  # (N,)
    steering_scale: np.ndarray      # (N,)
    delay: np.ndarray               # (N,) int steps
    yaw_rate_lag: np.ndarray        # (N,) s
    stiffness_scale: np.ndarray     # (N,)
    ids: np.ndarray = None          # (N,) global run indices (noise streams); default 0..N-1

    def __post_init__(self) -> None:
        if self.ids is None:
            self.ids = np.arange(len(self.delay))

    def subset(self, sel: np.ndarray) -> "Variants":
        """The variants of the runs ``sel`` (indices into this set), keeping their ids."""
        return Variants(self.seed, self.position_offset[sel], self.heading_offset[sel],
                        self.acceleration_scale[sel], self.steering_scale[sel], self.delay[sel],
                        self.yaw_rate_lag[sel], self.stiffness_scale[sel], self.ids[sel])

    @property
    def n(self) -> int:
        return len(self.delay)

    def run(self, i: int) -> dict[str, Any]:
        """The draws of run i as plain Python values."""
        return {"position_offset": self.position_offset[i].tolist(),
                "heading_offset": self.heading_offset[i].tolist(),
                "acceleration_scale": float(self.acceleration_scale[i]),
                "steering_scale": float(self.steering_scale[i]), "delay": int(self.delay[i]),
                "yaw_rate_lag": float(self.yaw_rate_lag[i]),
                "stiffness_scale": float(self.stiffness_scale[i])}


def _uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    lo, hi = lo_hi
    u = rng.random()
    return lo if lo == hi else lo + (hi - lo) * u


def sample_variants(cfg: MCConfig, n_followers: int, runs: int | None = None) -> Variants:
    """Draw ``runs`` (default ``cfg.runs``) variants; run i from ``default_rng([seed, i])``.

    Every quantity is drawn for every run in a fixed order (even when its range is degenerate),
    so changing one distribution does not reshuffle the others.
    """
    n = cfg.runs if runs is None else runs
    pos = np.zeros((n, n_followers, 2))
    head = np.zeros((n, n_followers))
    acc, steer, lag, stiff = (np.ones(n), np.ones(n), np.zeros(n), np.ones(n))
    delay = np.zeros(n, dtype=int)
    for i in range(n):
        rng = np.random.default_rng([cfg.seed, i])
        zp = rng.standard_normal((n_followers, 2))
        zh = rng.standard_normal(n_followers)
        if cfg.position_std > 0:
            pos[i] = cfg.position_std * zp
        if cfg.heading_std > 0:
            head[i] = cfg.heading_std * zh
        acc[i] = _uniform(rng, cfg.acceleration_scale)
        steer[i] = _uniform(rng, cfg.steering_scale)
        lo, hi = cfg.delay_steps
        delay[i] = int(rng.integers(lo, hi + 1))
        lag[i] = _uniform(rng, cfg.yaw_rate_lag)
        stiff[i] = _uniform(rng, cfg.cornering_stiffness_scale)
    return Variants(cfg.seed, pos, head, acc, steer, delay, lag, stiff)


def noise_generator(seed: int, run: int) -> np.random.Generator:
    """The sensor-noise stream of a run (standard normals, layout (K, n_f, n_ref + 1, 3))."""
    return np.random.default_rng([seed, run, 1])


def noisy_poses(poses: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Poses ``(..., 7)`` with ``noise`` ``(..., 3)`` [dx, dy, dyaw] (m, m, rad) applied:
    position shifted in map x, y; attitude rotated by dyaw about map z (q <- q_z(dyaw) q)."""
    out = np.array(poses, dtype=float, copy=True)
    out[..., 0] += noise[..., 0]
    out[..., 1] += noise[..., 1]
    h = 0.5 * noise[..., 2]
    cz, sz = np.cos(h), np.sin(h)
    x, y, z, w = (poses[..., i] for i in range(3, 7))
    out[..., 3] = cz * x - sz * y
    out[..., 4] = cz * y + sz * x
    out[..., 5] = cz * z + sz * w
    out[..., 6] = cz * w - sz * z
    return out


# --------------------------------------------------------------------------------------------
# leader (nn_leader_follower): RK4 vectorized across variants
# --------------------------------------------------------------------------------------------

def scaled_leader_section(section: Mapping[str, Any], acc_scale: float, steer_scale: float,
                          stiffness_scale: float) -> dict[str, Any]:
    """A scenario ``leader`` section with the pulse values and cornering stiffnesses scaled."""
    sec = copy.deepcopy(dict(section))
    acc_scale, steer_scale = float(acc_scale), float(steer_scale)
    stiffness_scale = float(stiffness_scale)
    for key, s in (("surge_acceleration", acc_scale), ("steering_rate", steer_scale)):
        if sec.get(key):
            sec[key] = [{**p, "value": float(p["value"]) * s} for p in sec[key]]
    if stiffness_scale != 1.0:
        veh = leader_config({k: v for k, v in sec.items() if k != "name"})["vehicle"]
        sec["vehicle"] = {**dict(sec.get("vehicle", {})),
                          "cornering_stiffness_front":
                              veh["cornering_stiffness_front"] * stiffness_scale,
                          "cornering_stiffness_rear":
                              veh["cornering_stiffness_rear"] * stiffness_scale}
    return sec


def simulate_leader_batch(config: Mapping[str, Any], dt: float, t_end: float,
                          acc_scale: np.ndarray, steer_scale: np.ndarray,
                          stiffness_scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`sim_world.leader_model.simulate_leader` for M variants at once (numpy RK4).

    The surge-acceleration / steering-rate profiles are the configured ones times
    ``acc_scale`` / ``steer_scale`` ``(M,)``; both axle cornering stiffnesses are times
    ``stiffness_scale`` ``(M,)``.

    Returns:
        ``(state (M, S, 3) [X, Y, psi], nu (M, S, 3) [u, v, r])`` at t = 0, dt, ..., t_end.
    """
    veh = config["vehicle"]
    m, iz, lf, lr = veh["mass"], veh["yaw_inertia"], veh["lf"], veh["lr"]
    cc, ee = veh["pacejka_C"], veh["pacejka_E"]
    df, dr = peak_lateral_forces(veh)
    sa = np.asarray(acc_scale, float)
    sw = np.asarray(steer_scale, float)
    ss = np.asarray(stiffness_scale, float)
    nm = len(sa)
    bfr = np.stack([(veh["cornering_stiffness_front"] * ss) / (cc * df),
                    (veh["cornering_stiffness_rear"] * ss) / (cc * dr)])  # (2, M)
    dfr = np.array([[df], [dr]])
    lfr = np.array([[lf], [-lr]])
    sub = max(1, int(round(dt / config["integration_step"])))
    h = dt / sub
    n_samples = int(round(t_end / dt)) + 1
    n_steps = (n_samples - 1) * sub
    t_half = np.arange(2 * n_steps + 1) * (0.5 * h)
    acc = _profile(config["surge_acceleration"], t_half)
    omg = _profile(config["steering_rate"], t_half)

    # per-step scalar increments of the (scale-linear) surge and steering integrals
    a0, a1, a2 = acc[0:-1:2], acc[1::2], acc[2::2]
    w0, w1, w2 = omg[0:-1:2], omg[1::2], omg[2::2]
    hh, h6 = 0.5 * h, h / 6.0
    du = np.stack([hh * a0, hh * a1, h * a1, h6 * (a0 + 4 * a1 + a2)], 1).tolist()
    dd = np.stack([hh * w0, hh * w1, h * w1, h6 * (w0 + 4 * w1 + w2)], 1).tolist()
    arctan, arctan2, sin, cos = np.arctan, np.arctan2, np.sin, np.cos

    def deriv(y: np.ndarray, u: np.ndarray, dl: np.ndarray) -> np.ndarray:
        """dY/dt ``(5, M)`` of Y = [X, Y, psi, v, r]."""
        psi, v, r = y[2], y[3], y[4]
        al = arctan2(v + lfr * r, u)                       # (2, M) front, rear
        al *= -1.0
        al[0] += dl
        a = bfr * al
        fy = dfr * sin(cc * arctan(a - ee * (a - arctan(a))))
        fyfc = fy[0] * cos(dl)
        k = np.empty((5, nm))
        c, s = cos(psi), sin(psi)
        k[0] = u * c - v * s
        k[1] = u * s + v * c
        k[2] = r
        k[3] = (fyfc + fy[1]) / m - u * r
        k[4] = (lf * fyfc - lr * fy[1]) / iz
        return k

    ini = config["initial"]
    y = np.zeros((5, nm))
    y[0], y[1], y[2] = float(ini["x"]), float(ini["y"]), float(ini["psi"])
    u = np.full(nm, float(ini["u"]))
    dl = np.zeros(nm)
    state = np.empty((nm, n_samples, 3))
    nu = np.empty((nm, n_samples, 3))
    state[:, 0] = y[0:3].T
    nu[:, 0, 0], nu[:, 0, 1], nu[:, 0, 2] = u, y[3], y[4]
    for n in range(n_steps):
        (ua, ub, uc, ud), (da, db, dc, dd_) = du[n], dd[n]
        k1 = deriv(y, u, dl)
        k2 = deriv(y + hh * k1, u + sa * ua, dl + sw * da)
        k3 = deriv(y + hh * k2, u + sa * ub, dl + sw * db)
        k4 = deriv(y + h * k3, u + sa * uc, dl + sw * dc)
        k2 += k3
        k2 *= 2.0
        k2 += k1
        k2 += k4
        y = y + h6 * k2
        u = u + sa * ud
        dl = dl + sw * dd_
        if (n + 1) % sub == 0:
            j = (n + 1) // sub
            state[:, j] = y[0:3].T
            nu[:, j, 0], nu[:, j, 1], nu[:, j, 2] = u, y[3], y[4]
    return state, nu


def leader_on_grid(state: np.ndarray, nu: np.ndarray, initial_speed: float, dt_traj: float,
                   times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`LeaderTrajectory.sample` of M trajectories ``(M, S, 3)`` at ``times`` ``(K,)``:
    ``(planar (M, K, 3), nu (M, K, 3))`` (t < 0: straight at u(0) into the t = 0 pose)."""
    nm, ns = state.shape[:2]
    out = np.empty((nm, len(times), 3))
    nuo = np.empty((nm, len(times), 3))
    x0, y0, p0 = state[:, 0, 0], state[:, 0, 1], state[:, 0, 2]
    for k, t in enumerate(times):
        if t < 0.0:
            out[:, k, 0] = x0 + initial_speed * t * np.cos(p0)
            out[:, k, 1] = y0 + initial_speed * t * np.sin(p0)
            out[:, k, 2] = p0
            nuo[:, k] = (initial_speed, 0.0, 0.0)
        else:
            j = min(int(round(t / dt_traj)), ns - 1)
            out[:, k], nuo[:, k] = state[:, j], nu[:, j]
    return out, nuo


# --------------------------------------------------------------------------------------------
# follower model with yaw-rate lag
# --------------------------------------------------------------------------------------------

def lag_coefficients(lag: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{-dt/T}, T (1 - e^{-dt/T}) / dt)`` of lags T ``(...)`` (s); (0, 0) for T = 0."""
    lag = np.asarray(lag, float)
    with np.errstate(divide="ignore"):
        decay = np.where(lag > 0, np.exp(-dt / np.where(lag > 0, lag, 1.0)), 0.0)
    return decay, lag * (1.0 - decay) / dt


def lag_unicycle_step(states: np.ndarray, r_act: np.ndarray, u: np.ndarray, r_cmd: np.ndarray,
                      lag: np.ndarray, dt: float,
                      coeffs: tuple[np.ndarray, np.ndarray] | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle whose yaw rate follows ``r_cmd`` through a first-order lag T = ``lag`` (s).

    Exact over dt for the yaw rate and the heading (``r(t+dt) = r_c + (r - r_c) e^{-dt/T}``,
    heading change ``r_c dt + (r - r_c) T (1 - e^{-dt/T})``); the position uses the exact arc
    with the step-mean yaw rate (error O(dt^2 |r_dot|) per step, a modelling decision). T = 0
    reproduces :class:`sim_world.vehicles.Unicycle` bit for bit.

    Args:
        states: ``(..., 3)`` [x, y, psi]; r_act: ``(...)`` realised yaw rate (rad/s);
        u, r_cmd: ``(...)`` held commands (m/s, rad/s); lag: T ``(...)`` (s);
        coeffs: :func:`lag_coefficients` of ``lag`` (precomputed), optional.

    Returns:
        ``(states, r_act)`` after dt.
    """
    decay, gain = coeffs if coeffs is not None else lag_coefficients(lag, dt)
    diff = r_act - r_cmd
    r_mean = r_cmd + diff * gain
    return unicycle_arc(states, u, r_mean, dt), r_cmd + diff * decay


class LagUnicycle:
    """:class:`sim_world.vehicles.VehicleModel` of :func:`lag_unicycle_step`; state
    [x, y, psi, r] (r = realised yaw rate, rad/s, starts at 0)."""

    state_size = 4

    def __init__(self, lag: float) -> None:
        self.lag = float(lag)

    def step(self, states: np.ndarray, commands: np.ndarray, dt: float) -> np.ndarray:
        commands = np.asarray(commands, dtype=float)
        xy, r = lag_unicycle_step(states[:, 0:3], states[:, 3], commands[:, 0], commands[:, 5],
                                  np.full(len(states), self.lag), dt)
        return np.concatenate([xy, r[:, None]], axis=1)

    def planar(self, states: np.ndarray) -> np.ndarray:
        return states[:, 0:3]

    def body_velocity(self, states: np.ndarray, commands: np.ndarray) -> np.ndarray:
        commands = np.asarray(commands, dtype=float)
        return np.stack([commands[:, 0], np.zeros(len(commands)), states[:, 3]], axis=-1)


# --------------------------------------------------------------------------------------------
# metrics
# --------------------------------------------------------------------------------------------

METRICS = ("settle_time", "steady_error", "min_pair_distance", "effort_accel", "effort_yaw",
           "flip_steps")
# metric -> (unit, higher is worse)
METRIC_INFO = {"settle_time": ("s", True), "steady_error": ("m", True),
               "min_pair_distance": ("m", False), "effort_accel": ("m^2/s^3", True),
               "effort_yaw": ("rad/s", True), "flip_steps": ("steps", True)}


def _pair_min(pos: np.ndarray) -> np.ndarray:
    """Min distance between any two of ``(..., n, k)`` positions -> ``(...)``."""
    i, j = np.triu_indices(pos.shape[-2], 1)
    if len(i) == 0:
        return np.full(pos.shape[:-2], np.inf)
    return np.linalg.norm(pos[..., i, :] - pos[..., j, :], axis=-1).min(axis=-1)


def steady_start(t: np.ndarray, cfg: MCConfig) -> float:
    """Start of the steady window (s): ``cfg.t_steady`` or, when None, 60 % of the way from
    max(t_start, 0) to t_end (the last 40 %, like ``formation-eval``; 15 s for the 25 s V)."""
    if cfg.t_steady is not None:
        return float(cfg.t_steady)
    t0 = max(float(t[0]), 0.0)
    return t0 + 0.6 * (float(t[-1]) - t0)


def finish_metrics(t: np.ndarray, worst: np.ndarray, cfg: MCConfig,
                   min_pair: np.ndarray, effort_accel: np.ndarray, effort_yaw: np.ndarray,
                   flips: np.ndarray, nonfinite: np.ndarray) -> dict[str, np.ndarray]:
    """Per-run metric arrays ``(N,)`` from the worst-follower error series ``(K, N)`` and the
    accumulated quantities (see the module docstring)."""
    n = worst.shape[1]
    settle = np.array([M.settle_time_below(t, worst[:, i], cfg.settle_threshold, 0.0)
                       for i in range(n)])
    sel = t > steady_start(t, cfg)
    with np.errstate(invalid="ignore"):
        steady = worst[sel].max(axis=0) if sel.any() else np.full(n, np.nan)
    bad_err = ~(steady <= cfg.fail_error)
    failed = nonfinite | (flips > 0) | bad_err
    return {"settle_time": settle, "steady_error": steady, "min_pair_distance": min_pair,
            "effort_accel": effort_accel, "effort_yaw": effort_yaw,
            "flip_steps": flips.astype(float), "nonfinite": nonfinite,
            "error_above_limit": bad_err, "failed": failed}


def run_metrics(run: Mapping[str, Any], cfg: MCConfig, true_error: bool) -> dict[str, float]:
    """Metrics of one :func:`run_offline` result (the looped path).

    Args:
        true_error: use the truth position error of spec §12 (``nn_leader_follower``: first
            reference = leader, commanded slot from ``status.commanded``); otherwise the worst
            of ``status.position_error``.
    """
    t = np.asarray(run["t"])
    names = list(run["vehicle_names"])
    fi = [names.index(nm) for nm in run["follower_names"]]
    pl = np.asarray(run["planar"])
    if true_error:
        li = names.index(run["reference_names"][0])
        f_c = np.stack([np.asarray(run["status.commanded.distance"], float),
                        np.asarray(run["status.commanded.bearing"], float)], axis=-1)
        worst = M.worst_norm(M.position_error_leader_axes(pl[:, li], pl[:, fi], f_c))
    else:
        worst = np.asarray(run["status.position_error"], float).max(axis=-1)
    poses = np.asarray(run["poses"])
    cmds = np.asarray(run["commands"])
    nonfinite = not (np.isfinite(poses).all() and np.isfinite(cmds).all())
    pos3 = poses[..., 0:3]
    min_pair = float(np.min(_pair_min(pos3)))
    dt = float(t[1] - t[0])
    sel = t >= -1e-9
    u, r = cmds[sel][..., 0], cmds[sel][..., 5]
    effort_accel = float(np.mean(np.sum(np.diff(u, axis=0) ** 2, axis=0) / dt))
    effort_yaw = float(np.mean(np.abs(r)))
    flips = float(np.sum(run["status.heading_flip"])) if "status.heading_flip" in run else 0.0
    out = finish_metrics(t, worst[:, None], cfg, np.array([min_pair]), np.array([effort_accel]),
                         np.array([effort_yaw]), np.array([flips]), np.array([nonfinite]))
    return {k: (bool(v[0]) if v.dtype == bool else float(v[0])) for k, v in out.items()}


def distributions(per_run: Mapping[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Median, p95 and worst of every metric over the runs.

    "p95" and "worst" are on the bad side: the 95th percentile / max for metrics where higher
    is worse, the 5th percentile / min for ``min_pair_distance``. Non-finite values (e.g. a
    run that never settles: NaN) are left out and counted in ``n_nan``.
    """
    out = {}
    for name in METRICS:
        x = np.asarray(per_run[name], float)
        ok = x[np.isfinite(x)]
        higher_worse = METRIC_INFO[name][1]
        if ok.size:
            p = np.percentile(ok, [50, 95 if higher_worse else 5])
            worst = ok.max() if higher_worse else ok.min()
            stats = {"median": float(p[0]), "p95": float(p[1]), "worst": float(worst)}
        else:
            stats = {"median": math.nan, "p95": math.nan, "worst": math.nan}
        stats.update({"n": int(x.size), "n_nan": int(x.size - ok.size),
                      "unit": METRIC_INFO[name][0]})
        out[name] = stats
    return out


def failure_summary(per_run: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Counts of the failure kinds and the failed run indices."""
    failed = np.asarray(per_run["failed"], bool)
    return {"runs": int(failed.size), "failed": int(failed.sum()),
            "rate": float(failed.mean()) if failed.size else math.nan,
            "nonfinite": int(np.sum(per_run["nonfinite"])),
            "heading_flip": int(np.sum(np.asarray(per_run["flip_steps"]) > 0)),
            "error_above_limit": int(np.sum(per_run["error_above_limit"])),
            "failed_runs": np.flatnonzero(failed).tolist()}


# --------------------------------------------------------------------------------------------
# batched execution (nn_leader_follower)
# --------------------------------------------------------------------------------------------

def _initial_states(setup: Setup, var: Variants) -> np.ndarray:
    """``(N, n_f, 3)`` perturbed initial follower states [x, y, psi] (inertial)."""
    nominal = np.asarray(setup.extra["initial_states"], float)
    n = var.n
    out = np.repeat(nominal[None], n, axis=0)
    moved = np.any(var.position_offset != 0, axis=(1, 2)) | np.any(var.heading_offset != 0, 1)
    if not moved.any():
        return out
    traj = setup.extra["leader_trajectory"]
    lead = traj.sample(setup.t_start)[0]
    c, s = math.cos(lead[2]), math.sin(lead[2])
    followers = setup.scenario["followers"]
    for i in np.flatnonzero(moved):
        for j, f in enumerate(followers):
            init = f.get("initial", {})
            xr = float(init["x"]) + var.position_offset[i, j, 0]
            yr = float(init["y"]) + var.position_offset[i, j, 1]
            x, y = lead[0] + c * xr - s * yr, lead[1] + s * xr + c * yr
            heading = init.get("heading", "at_leader")
            psi = (math.atan2(lead[1] - y, lead[0] - x) if heading == "at_leader"
                   else lead[2] + float(heading))
            out[i, j] = (x, y, psi + var.heading_offset[i, j])
    return out


def _leaders(setup: Setup, var: Variants, times: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Leader planar/nu on the time grid per distinct variant ``(M, K, 3)`` and the run ->
    variant index ``(N,)``. The nominal variant uses the scheme's own trajectory."""
    keys = np.stack([var.acceleration_scale, var.steering_scale, var.stiffness_scale], 1)
    uniq, index = np.unique(keys, axis=0, return_inverse=True)
    traj = setup.extra["leader_trajectory"]
    states = np.empty((len(uniq), len(traj.t), 3))
    nus = np.empty_like(states)
    nominal = np.all(uniq == 1.0, axis=1)
    states[nominal], nus[nominal] = traj.state, traj.nu
    other = np.flatnonzero(~nominal)
    if other.size:
        sec = {k: v for k, v in setup.scenario["leader"].items() if k != "name"}
        t_end = float(setup.scenario["t_end"])
        st, nu = simulate_leader_batch(leader_config(sec), setup.dt, t_end, uniq[other, 0],
                                       uniq[other, 1], uniq[other, 2])
        states[other], nus[other] = st, nu
    lp, lnu = leader_on_grid(states, nus, traj.initial_speed, traj.dt, times)
    return lp, lnu, np.asarray(index).reshape(-1)


def run_batched(setup: Setup, cfg: MCConfig, var: Variants | None = None,
                progress: Progress | None = None, record: bool = False) -> dict[str, Any]:
    """All variants of an ``nn_leader_follower`` setup stepped together.

    Loop order per step k equals :func:`run_offline`: poses of step k (through the quaternion
    form) -> measurement (noise, delay) -> one :class:`NNAdaptiveBatch` step for all
    N x n_f followers -> follower arcs. ``progress(1)`` after every time step.

    Returns:
        dict with ``t`` ``(K,)``, ``per_run`` (metric arrays ``(N,)``), ``worst_error``
        ``(K, N)`` (m) and, with ``record=True``, ``planar`` ``(K, N, n_vehicles, 3)`` and
        ``commands`` ``(K, N, n_f, 2)`` [u, r].
    """
    if "leader_trajectory" not in setup.extra or "initial_states" not in setup.extra:
        raise ValueError("run_batched needs an nn_leader_follower setup")
    var = var or sample_variants(cfg, len(setup.follower_names))
    n, nf = var.n, len(setup.follower_names)
    n_k = setup.n_steps + 1
    times = np.array([setup.time(k) for k in range(n_k)])
    lead_p, lead_nu, lidx = _leaders(setup, var, times)
    same_leader = lead_p.shape[0] == 1
    params = setup.controller_params(setup.follower_names[0])
    specs = np.array([setup.extra["specs"][nm] for nm in setup.follower_names], float)
    ctrl = NNAdaptiveBatch(params, specs=np.tile(specs, (n, 1)))
    truth_nu = ctrl.law == "true_delta"
    f_c = np.tile(specs, (n, 1)).reshape(n, nf, 2)
    states = _initial_states(setup, var)
    r_act = np.zeros((n, nf))
    lag = np.repeat(var.yaw_rate_lag[:, None], nf, axis=1)
    use_lag = bool(np.any(lag > 0))
    lag_c = lag_coefficients(lag, setup.dt)
    noise_on = cfg.noise_position_std > 0 or cfg.noise_yaw_std > 0
    scale = np.array([cfg.noise_position_std, cfg.noise_position_std, cfg.noise_yaw_std])
    gens = [noise_generator(cfg.seed, int(i)) for i in var.ids] if noise_on else []
    chunk, noise = 100, None
    dmax = int(var.delay.max())
    hist = np.empty((dmax + 1, n, nf, 2, 3)) if dmax > 0 else None
    worst = np.empty((n_k, n))
    min_pair = np.full(n, np.inf)
    e_accel, e_yaw, n_pos = np.zeros(n), np.zeros(n), 0
    flips = np.zeros(n)
    nonfinite = np.zeros(n, bool)
    u_prev = None
    rec_pl = np.empty((n_k, n, nf + 1, 3)) if record else None
    rec_cmd = np.empty((n_k, n, nf, 2)) if record else None
    rows = np.arange(n)
    dt = setup.dt
    for k in range(n_k):
        tk = times[k]
        lp = lead_p[0, k][None] if same_leader else lead_p[lidx, k]
        allp = np.empty((n, nf + 1, 3))
        allp[:, 0] = lp
        allp[:, 1:] = states
        poses = from_planar(allp)                                   # (N, n_f + 1, 7)
        pl = planar(poses)                                          # what a message carries
        if noise_on:
            if k % chunk == 0:
                m = min(chunk, n_k - k)
                noise = np.stack([g.standard_normal((m, nf, 2, 3)) for g in gens], 1) * scale
            seen = np.empty((n, nf, 2, 7))
            seen[:, :, 0] = poses[:, None, 0]
            seen[:, :, 1] = poses[:, 1:]
            meas = planar(noisy_poses(seen, noise[k % chunk]))     # (N, n_f, 2, 3)
        else:
            meas = np.empty((n, nf, 2, 3))
            meas[:, :, 0] = pl[:, None, 0]
            meas[:, :, 1] = pl[:, 1:]
        if hist is not None:
            hist[k % (dmax + 1)] = meas
            meas = hist[np.maximum(k - var.delay, 0) % (dmax + 1), rows]
        nu = None
        if truth_nu:
            lnu = lead_nu[0, k][None] if same_leader else lead_nu[lidx, k]
            nu = np.repeat(np.broadcast_to(lnu, (n, 3)), nf, axis=0)
        u, r = ctrl.step(tk, meas[:, :, 0].reshape(n * nf, 3), meas[:, :, 1].reshape(n * nf, 3),
                         nu)
        u2, r2 = u.reshape(n, nf), r.reshape(n, nf)
        # metrics on the truth (the published poses)
        e_p = M.position_error_leader_axes(pl[:, 0], pl[:, 1:], f_c)
        worst[k] = M.worst_norm(e_p)
        min_pair = np.minimum(min_pair, _pair_min(pl[:, :, 0:2]))
        nonfinite |= ~(np.isfinite(allp).all(axis=(1, 2)) & np.isfinite(u2).all(1)
                       & np.isfinite(r2).all(1))
        flips += ctrl.flip.reshape(n, nf).sum(axis=1)
        if tk >= -1e-9:
            if u_prev is not None:
                e_accel += ((u2 - u_prev) ** 2).mean(axis=1) / dt
            e_yaw += np.abs(r2).mean(axis=1)
            n_pos += 1
            u_prev = u2
        if record:
            rec_pl[k], rec_cmd[k, ..., 0], rec_cmd[k, ..., 1] = pl, u2, r2
        if k < setup.n_steps:
            if use_lag:
                states, r_act = lag_unicycle_step(states, r_act, u2, r2, lag, dt, lag_c)
            else:
                states = unicycle_arc(states, u2, r2, dt)
        if progress is not None:
            progress(1)
    per_run = finish_metrics(times, worst, cfg, min_pair, e_accel, e_yaw / max(n_pos, 1),
                             flips, nonfinite)
    out: dict[str, Any] = {"t": times, "per_run": per_run, "worst_error": worst}
    if record:
        out["planar"], out["commands"] = rec_pl, rec_cmd
    return out


_FORKED: tuple | None = None  # (setup, cfg, var) inherited by forked workers


def _worker(conn: Any, sel: np.ndarray) -> None:
    try:
        setup, cfg, var = _FORKED
        res = run_batched(setup, cfg, var.subset(sel))
        conn.send(("ok", res["per_run"], res["worst_error"]))
    except Exception as err:  # pragma: no cover - reported by the parent
        conn.send(("error", f"{type(err).__name__}: {err}", None))
    finally:
        conn.close()


def run_batched_parallel(setup: Setup, cfg: MCConfig, var: Variants | None = None,
                         workers: int = 2, progress: Progress | None = None) -> dict[str, Any]:
    """:func:`run_batched` with the runs split over ``workers`` processes (fork; Linux).

    Each worker steps its share of the runs as one batch; this process steps the first share
    and reports its time steps to ``progress``. Same numbers as one batch (run i keeps its
    draws and its noise stream).
    """
    global _FORKED
    import multiprocessing as mp

    var = var or sample_variants(cfg, len(setup.follower_names))
    workers = max(1, min(int(workers), var.n))
    if workers == 1:
        return run_batched(setup, cfg, var, progress)
    ctx = mp.get_context("fork")
    chunks = np.array_split(np.arange(var.n), workers)
    _FORKED = (setup, cfg, var)
    procs = []
    try:
        for sel in chunks[1:]:
            recv, send = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_worker, args=(send, sel), daemon=True)
            proc.start()
            send.close()
            procs.append((proc, recv))
        first = run_batched(setup, cfg, var.subset(chunks[0]), progress)
        parts = [(first["per_run"], first["worst_error"])]
        for proc, recv in procs:
            status, a, b = recv.recv()
            if status != "ok":
                raise RuntimeError(f"Monte-Carlo worker failed: {a}")
            parts.append((a, b))
    finally:
        _FORKED = None
        for proc, _ in procs:
            proc.join(timeout=5)
            if proc.is_alive():  # pragma: no cover
                proc.terminate()
    per_run = {k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}
    return {"t": first["t"], "per_run": per_run,
            "worst_error": np.concatenate([p[1] for p in parts], axis=1)}


# --------------------------------------------------------------------------------------------
# looped execution (any scheme)
# --------------------------------------------------------------------------------------------

class MeasuredController:
    """Wraps a :class:`~sim_world.scheme.Controller`: noise and delay on the poses it sees.

    Args:
        inner: the controller; j: its follower index; noise: ``(K, n_f, n_ref + 1, 3)``
            scaled noise of the run (None: none); delay: steps (int);
        noisy_references: False leaves the reference poses exact (virtual references from a
            ``Setup.reference_source`` are computed and published, not sensed); the delay
            applies to them all the same.
    """

    def __init__(self, inner: Any, j: int, noise: np.ndarray | None, delay: int,
                 t_start: float, dt: float, noisy_references: bool = True) -> None:
        self.inner, self.j, self.noise, self.delay = inner, j, noise, int(delay)
        self.noisy_references = noisy_references
        self.t_start, self.dt = t_start, dt
        self.needs_leader_twist = bool(getattr(inner, "needs_leader_twist", False))
        self._hist: list[tuple[np.ndarray, np.ndarray]] = []

    def step(self, t: float, reference_poses: np.ndarray, own_pose: np.ndarray,
             **kw: Any) -> np.ndarray:
        refs = np.asarray(reference_poses, float).reshape(-1, 7)
        own = np.asarray(own_pose, float)
        if self.noise is not None:
            k = int(round((t - self.t_start) / self.dt))
            nz = self.noise[k, self.j]
            if self.noisy_references:
                refs = noisy_poses(refs, nz[:-1])
            own = noisy_poses(own, nz[-1])
        self._hist.append((refs, own))
        refs, own = self._hist[max(len(self._hist) - 1 - self.delay, 0)]
        if len(self._hist) > self.delay + 1:
            self._hist.pop(0)
        return self.inner.step(t, refs, own, **kw)

    def status(self) -> dict[str, Any]:
        return self.inner.status()


def _nn_variant_scenario(scenario: dict[str, Any], setup: Setup, var: Variants,
                         i: int) -> dict[str, Any]:
    """Scenario mapping of run i of an ``nn_leader_follower`` scenario."""
    sc = copy.deepcopy(scenario)
    sc["leader"] = {**scaled_leader_section(sc["leader"], var.acceleration_scale[i],
                                            var.steering_scale[i], var.stiffness_scale[i])}
    if np.any(var.position_offset[i] != 0) or np.any(var.heading_offset[i] != 0):
        lead = [float(v) for v in setup.extra["leader_trajectory"].sample(setup.t_start)[0]]
        for j, f in enumerate(sc["followers"]):
            init = dict(f.get("initial", {}))
            init["x"] = float(init["x"]) + float(var.position_offset[i, j, 0])
            init["y"] = float(init["y"]) + float(var.position_offset[i, j, 1])
            if init.get("heading", "at_leader") == "at_leader":
                c, s = math.cos(lead[2]), math.sin(lead[2])
                x = lead[0] + c * init["x"] - s * init["y"]
                y = lead[1] + s * init["x"] + c * init["y"]
                rel = math.atan2(lead[1] - y, lead[0] - x) - lead[2]
            else:
                rel = float(init["heading"])
            init["heading"] = float(rel + float(var.heading_offset[i, j]))
            f["initial"] = init
    return sc


def _vl_variant_scenario(scenario: dict[str, Any], setup: Setup, var: Variants,
                         i: int) -> dict[str, Any]:
    """Run i of a ``virtual_leader`` scenario: follower x, y, heading columns perturbed, the
    VL1 yaw-rate amplitude times the steering scale."""
    sc = copy.deepcopy(scenario)
    fol = sc["followers"]
    for j in range(len(fol["x"])):
        fol["x"][j] = float(fol["x"][j]) + float(var.position_offset[i, j, 0])
        fol["y"][j] = float(fol["y"][j]) + float(var.position_offset[i, j, 1])
        fol["heading"][j] = float(fol["heading"][j]) + float(var.heading_offset[i, j])
    yr = sc.get("virtual_leaders", {}).get("vl1", {}).get("yaw_rate")
    if isinstance(yr, dict) and "amplitude" in yr:
        yr["amplitude"] = float(yr["amplitude"]) * float(var.steering_scale[i])
    return sc


# scheme -> (variant scenario builder, randomizations it applies)
SCHEME_HOOKS: dict[str, tuple[Callable[..., dict[str, Any]], frozenset]] = {
    "nn_leader_follower": (_nn_variant_scenario,
                           frozenset({"initial_pose", "maneuver", "model"})),
    "virtual_leader": (_vl_variant_scenario, frozenset({"initial_pose", "maneuver"})),
}
GENERIC = frozenset({"sensor_noise", "delay"})
# randomization kind -> the MCConfig fields that set it
_KIND_FIELDS = {"initial_pose": ("position_std", "heading_std"),
                       "maneuver": ("acceleration_scale", "steering_scale"),
                       "model": ("yaw_rate_lag", "cornering_stiffness_scale")}


def supported(scheme: str) -> frozenset:
    """Randomizations available for a scheme."""
    return GENERIC | SCHEME_HOOKS.get(scheme, (None, frozenset()))[1]


def check_support(scheme: str, cfg: MCConfig) -> list[str]:
    """Notes on active randomizations a scheme does not support (ignored).

    Raises:
        MCConfigError: when such a randomization was set explicitly in the configuration.
    """
    notes = []
    ok = supported(scheme)
    for kind, active in cfg.randomized().items():
        if active and kind not in ok:
            fields = [f for f in _KIND_FIELDS.get(kind, ()) if f in cfg.explicit]
            if fields:
                raise MCConfigError(f"randomization '{kind}' is not supported for scheme "
                                    f"'{scheme}' (set by {', '.join(fields)}); supported: "
                                    f"{', '.join(sorted(ok))}")
            notes.append(f"{kind} randomization not supported for scheme {scheme}: not applied")
    if scheme == "virtual_leader" and cfg.randomized()["maneuver"]:
        notes.append("virtual_leader: maneuver = steering_scale on vl1.yaw_rate.amplitude "
                     "(acceleration_scale unused)")
    return notes


def variant_setup(scenario: dict[str, Any], setup: Setup, cfg: MCConfig, var: Variants, i: int,
                  preset: str | None = None) -> tuple[Setup, bool]:
    """The Setup of run i (for :func:`run_offline`) and whether its controllers are wrapped
    (then run it with ``fast=False``)."""
    from sim_world.scenario import build_setup

    scheme = scenario["scheme"]
    hook = SCHEME_HOOKS.get(scheme)
    active = cfg.randomized()
    if hook and (active["initial_pose"] or active["maneuver"] or active["model"]):
        vs = build_setup(hook[0](scenario, setup, var, i), preset)
    else:
        vs = setup
    if scheme == "nn_leader_follower" and var.yaw_rate_lag[i] > 0:
        init = np.concatenate([vs.extra["initial_states"], np.zeros((len(vs.follower_names), 1))],
                              axis=1)
        traj = vs.extra["leader_trajectory"]
        lname = vs.reference_names[0]
        model = LagUnicycle(var.yaw_rate_lag[i])
        names, dt, t0 = list(vs.world_vehicles), vs.dt, vs.t_start
        fnames = list(vs.follower_names)
        vs = dataclasses.replace(vs, make_world=lambda: PlanarWorld(
            names, {lname: traj.sample}, fnames, model, init, dt, t0))
    noise_on = cfg.noise_position_std > 0 or cfg.noise_yaw_std > 0
    delay = int(var.delay[i])
    if not noise_on and delay == 0:
        return vs, False
    nf, nr = len(vs.follower_names), len(vs.reference_names)
    noise = None
    if noise_on:
        scale = np.array([cfg.noise_position_std, cfg.noise_position_std, cfg.noise_yaw_std])
        noise = noise_generator(cfg.seed, i).standard_normal((vs.n_steps + 1, nf, nr + 1, 3))
        noise *= scale
    base = vs.make_controller
    index = {nm: j for j, nm in enumerate(vs.follower_names)}
    extra = {k: v for k, v in vs.extra.items() if k != "make_batch_controller"}
    return dataclasses.replace(vs, make_controller=lambda nm: MeasuredController(
        base(nm), index[nm], noise, delay, vs.t_start, vs.dt,
        noisy_references=vs.reference_source is None), extra=extra), True


def run_looped(scenario: dict[str, Any], setup: Setup, cfg: MCConfig,
               var: Variants | None = None, preset: str | None = None,
               progress: Progress | None = None,
               keep_runs: bool = False) -> dict[str, Any]:
    """Run every variant with :func:`run_offline` one by one (any scheme).

    Args:
        scenario: the scenario mapping ``setup`` was built from (with any overrides applied).
        keep_runs: also return the :func:`run_offline` results (memory!).

    Returns:
        dict with ``per_run`` (metric arrays ``(N,)``) and, optionally, ``runs``.
    """
    var = var or sample_variants(cfg, len(setup.follower_names))
    true_error = scenario["scheme"] == "nn_leader_follower"
    rows, runs = [], []
    for i in range(var.n):
        vs, wrapped = variant_setup(scenario, setup, cfg, var, i, preset)
        run = run_offline(vs, fast=not wrapped)
        rows.append(run_metrics(run, cfg, true_error))
        if keep_runs:
            runs.append(run)
        if progress is not None:
            progress(1)
    per_run = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    out: dict[str, Any] = {"per_run": per_run}
    if keep_runs:
        out["runs"] = runs
    return out


# --------------------------------------------------------------------------------------------
# top level
# --------------------------------------------------------------------------------------------

def can_batch(setup: Setup) -> bool:
    """True when :func:`run_batched` applies (an ``nn_leader_follower`` setup)."""
    return (setup.scenario.get("scheme") == "nn_leader_follower"
            and "leader_trajectory" in setup.extra and "initial_states" in setup.extra)


def monte_carlo(scenario: dict[str, Any], setup: Setup, cfg: MCConfig, loop: bool = False,
                preset: str | None = None, progress: Progress | None = None,
                on_start: Callable[[str, int], None] | None = None,
                workers: int = 1) -> dict[str, Any]:
    """Run ``cfg.runs`` variants (batched when possible unless ``loop``) and summarize.

    ``on_start(mode, total)`` is called before running with mode "batched" (total = time steps)
    or "looped" (total = runs). ``workers`` > 1 splits a batched run over processes
    (:func:`run_batched_parallel`).

    Returns:
        dict: ``mode``, ``notes``, ``variants`` (per-run draws), ``per_run``,
        ``distributions``, ``failures``.
    """
    notes = check_support(scenario["scheme"], cfg)
    var = sample_variants(cfg, len(setup.follower_names))
    batched = can_batch(setup) and not loop
    if on_start is not None:
        on_start("batched" if batched else "looped", setup.n_steps + 1 if batched else var.n)
    if batched:
        res = run_batched_parallel(setup, cfg, var, workers, progress)
    else:
        res = run_looped(scenario, setup, cfg, var, preset, progress)
    per_run = res["per_run"]
    return {"mode": "batched" if batched else "looped", "notes": notes, "variants": var,
            "per_run": per_run, "distributions": distributions(per_run),
            "failures": failure_summary(per_run)}
