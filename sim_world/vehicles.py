"""Planar vehicle world models (ROS-free).

A :class:`VehicleModel` integrates a batch of simulated followers of one kind from held body
twist commands; :class:`PlanarWorld` composes such a batch with *prescribed* vehicles (e.g. a
leader replaying a precomputed trajectory) into the :class:`sim_world.setup.World` interface.
Other models (cars, ...) can be added in their own modules: implement :class:`VehicleModel`.

Arrays: planar states ``(n, state_size)`` whose first three entries are [x, y, psi]
(m, m, rad, inertial); commands ``(n, 6)`` body twists [vx, vy, vz, wx, wy, wz] (m/s, rad/s).
"""

from __future__ import annotations

from typing import Callable, Protocol, Sequence

import numpy as np

from formation_ctrl.geometry import unicycle_arc
from formation_ctrl.pose import TWIST_SIZE, from_planar

PrescribedMotion = Callable[[float], tuple[np.ndarray, np.ndarray]]
"""t (s) -> (planar state ``(3,)`` [x, y, psi], body velocity ``(3,)`` [u, v, r])."""


class VehicleModel(Protocol):
    """Dynamics of a batch of identical simulated vehicles."""

    state_size: int

    def step(self, states: np.ndarray, commands: np.ndarray, dt: float) -> np.ndarray:
        """States ``(n, state_size)`` after holding ``commands`` ``(n, 6)`` for dt (s)."""

    def planar(self, states: np.ndarray) -> np.ndarray:
        """``(n, 3)`` [x, y, psi] of the states."""

    def body_velocity(self, states: np.ndarray, commands: np.ndarray) -> np.ndarray:
        """``(n, 3)`` realised body velocity [u, v, r] under the held commands."""


class Unicycle:
    """Kinematic unicycle [5.1] with v = 0 (underactuated): state [x, y, psi].

    The command's surge ``vx`` and yaw rate ``wz`` are held over dt and integrated with the
    exact arc (:func:`formation_ctrl.geometry.unicycle_arc`); a commanded sway ``vy`` is ignored
    (the vehicle cannot realise it). psi is kept unwrapped; poses wrap it via the quaternion.
    """

    state_size = 3

    def step(self, states: np.ndarray, commands: np.ndarray, dt: float) -> np.ndarray:
        commands = np.asarray(commands, dtype=float)
        return unicycle_arc(states, commands[:, 0], commands[:, 5], dt)

    def planar(self, states: np.ndarray) -> np.ndarray:
        return states[:, 0:3]

    def body_velocity(self, states: np.ndarray, commands: np.ndarray) -> np.ndarray:
        commands = np.asarray(commands, dtype=float)
        return np.stack([commands[:, 0], np.zeros(len(commands)), commands[:, 5]], axis=-1)


class PlanarWorld:
    """World of prescribed vehicles plus one batch of modelled followers.

    Args:
        vehicle_names: all vehicles in publication order (``Setup.world_vehicles``).
        prescribed: name -> motion ``t -> (state (3,), nu (3,))``; these ignore commands.
        follower_names: the modelled vehicles, in the order of the command rows.
        model: their :class:`VehicleModel`.
        initial_states: ``(n_followers, model.state_size)`` at ``t_start``.
        dt: step (s); t_start: scenario time of the initial states (s).
    """

    def __init__(self, vehicle_names: Sequence[str], prescribed: dict[str, PrescribedMotion],
                 follower_names: Sequence[str], model: VehicleModel, initial_states: np.ndarray,
                 dt: float, t_start: float) -> None:
        names = list(vehicle_names)
        if sorted(names) != sorted(list(prescribed) + list(follower_names)):
            raise ValueError("vehicle_names must be the prescribed plus the follower names")
        self.names = names
        self.dt = float(dt)
        self.t_start = float(t_start)
        self.k = 0
        self.t = self.t_start
        self._prescribed = [(names.index(n), m) for n, m in prescribed.items()]
        self._fidx = np.array([names.index(n) for n in follower_names], dtype=int)
        self.model = model
        self.states = np.array(initial_states, dtype=float).reshape(len(self._fidx), -1)
        self._cmd = np.zeros((len(self._fidx), TWIST_SIZE))
        self._cache_k = -1
        self._cache: tuple[np.ndarray, np.ndarray] = (np.empty(0), np.empty(0))

    def planar_states(self) -> tuple[np.ndarray, np.ndarray]:
        """``(n_vehicles, 3)`` [x, y, psi] and ``(n_vehicles, 3)`` body velocities [u, v, r] now
        (computed once per step; do not modify)."""
        if self._cache_k == self.k:
            return self._cache
        xy = np.empty((len(self.names), 3))
        nu = np.empty((len(self.names), 3))
        for i, motion in self._prescribed:
            xy[i], nu[i] = motion(self.t)
        xy[self._fidx] = self.model.planar(self.states)
        nu[self._fidx] = self.model.body_velocity(self.states, self._cmd)
        self._cache_k, self._cache = self.k, (xy, nu)
        return xy, nu

    def poses(self) -> np.ndarray:
        """``(n_vehicles, 7)`` poses (map) in the order of ``vehicle_names``."""
        return from_planar(self.planar_states()[0])

    def twists(self) -> np.ndarray:
        """``(n_vehicles, 6)`` true body twists; followers: the command held since the last step
        (zero before the first step)."""
        nu = self.planar_states()[1]
        out = np.zeros((len(self.names), TWIST_SIZE))
        out[:, 0], out[:, 1], out[:, 5] = nu[:, 0], nu[:, 1], nu[:, 2]
        return out

    def step(self, commands: np.ndarray) -> None:
        """Advance by dt holding ``commands`` ``(n_followers, 6)``."""
        commands = np.asarray(commands, dtype=float).reshape(len(self._fidx), TWIST_SIZE)
        self.states = self.model.step(self.states, commands, self.dt)
        self._cmd = commands.copy()
        self.k += 1
        self.t = self.t_start + self.k * self.dt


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
    reproduces :class:`Unicycle` bit for bit.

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
    """:class:`VehicleModel` of :func:`lag_unicycle_step` (a unicycle whose yaw rate lags the
    command by T = ``lag`` s); state [x, y, psi, r] (r = realised yaw rate, rad/s, starts at 0)."""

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
