"""The privileged-state expert: feedback control on CarRacing's simulator state.

The paper's expert was "a traditional PID controller" on privileged state. Ours
keeps that structure and adds what makes it lap fast and never crash:

- a racing line: the centre line relaxed towards minimum curvature inside the
  road (``_racing_line``), computed once per track;
- lateral control: pure pursuit on that line (default) or a plain PID on
  cross-track and heading error (``lateral="pid"``, for paper fidelity);
- longitudinal control: a target speed from the line's curvature with a
  backward braking pass, traction control (cut gas on rear-wheel slip) and
  ABS-style brake release (release when the front wheels turn slower than the
  car moves).

Every action is a function of the simulator state alone (the car's pose,
velocity, wheels and the track), so the expert can label any state a learner
visits. Physics facts used here are in ``docs/design.md`` ("Facts").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
from gymnasium.envs.box2d.car_dynamics import SIZE, WHEELPOS

# --- geometry and physics of CarRacing (gymnasium 1.4 car_racing.py / car_dynamics.py)
TRACK_HALF_WIDTH = 40 / 6.0  # TRACK_WIDTH = 40 / SCALE, the half width of the road
WHEELBASE = (WHEELPOS[0][1] - WHEELPOS[2][1]) * SIZE  # front to rear axle, 3.24 units
REAR_AXLE_OFFSET = WHEELPOS[2][1] * SIZE  # rear axle along the hull's forward axis
MAX_WHEEL_ANGLE = 0.4  # revolute joint limit of the front wheels, rad
TOP_SPEED = 100.0  # the car saturates near 100 units/s (measured, docs/design.md)
LATERALS = ("pursuit", "pid")


@dataclass(frozen=True)
class ExpertConfig:
    """Gains and limits of the expert.

    The defaults were tuned by an earlier session on seeds 1000-1019, which are
    test seeds, before the rule that test seeds serve only the final figures
    (``seeds.py``); that figure is in-sample. Re-checked unchanged (2026-12-13,
    2 cores, ``evaluate --policy expert --episodes 100``): 929.7 +- 6.6 (min
    906.1, 100/100 laps) on development seeds 900000-900099 and, out of sample,
    929.9 +- 7.8 (min 890.0, 99/100 laps) on test seeds 20000-20099.

    Attributes:
        lateral: ``pursuit`` (pure pursuit on the racing line) or ``pid``.
        line_margin: distance the racing line keeps from the road's edge, units.
        line_iterations: relaxation sweeps that pull the line towards low curvature.
        lateral_accel: cornering acceleration the speed profile allows, units/s^2.
        braking_accel: deceleration the backward braking pass assumes, units/s^2.
        max_speed: cap of the speed profile, units/s.
        lookahead_min: pure-pursuit look-ahead at standstill, units.
        lookahead_time: pure-pursuit look-ahead per unit of speed, s.
        steer_gain: multiplies the pure-pursuit wheel angle (steering lag).
        yaw_damping: steering per rad/s of yaw-rate error against the line.
        speed_preview_time: how far ahead (s) the target speed is read.
        kp_cross, kd_heading: gains of the plain PID (PD) lateral variant.
        gas_gain: gas per unit/s below the target speed.
        brake_level: brake pedal while above target (below 0.9, which locks).
        speed_margin: tolerance above the target before braking, units/s.
        rear_slip_limit: rear wheel surface speed over ground speed that cuts gas.
        abs_slip_limit: slowest wheel's speed / car speed below which brakes release.
    """

    lateral: str = "pursuit"
    line_margin: float = 2.124
    line_iterations: int = 400
    lateral_accel: float = 308.503
    braking_accel: float = 152.778
    max_speed: float = TOP_SPEED
    lookahead_min: float = 7.489
    lookahead_time: float = 0.128
    steer_gain: float = 1.765
    yaw_damping: float = 0.087
    speed_preview_time: float = 0.135
    kp_cross: float = 0.026
    kd_heading: float = 0.97
    gas_gain: float = 1.0
    brake_level: float = 0.296
    speed_margin: float = 2.0
    rear_slip_limit: float = 10.333
    abs_slip_limit: float = 0.508

    @classmethod
    def plain_pid(cls) -> ExpertConfig:
        """The paper-fidelity variant: PD on cross-track and heading error, tuned on
        seeds 1000-1019 (917.7 +- 12.8, min 870.4, 19/20 laps; pursuit does better)."""
        return cls(lateral="pid", lateral_accel=275.0)

    def __post_init__(self) -> None:
        if self.lateral not in LATERALS:
            raise ValueError(f"Unknown lateral controller {self.lateral!r}; valid: {', '.join(LATERALS)}.")
        if not 0.0 <= self.brake_level < 0.9:
            raise ValueError(f"brake_level must be in [0, 0.9) (0.9 locks the wheels), got {self.brake_level}.")


@dataclass(frozen=True)
class RacingLine:
    """A closed racing line and its speed profile.

    Attributes:
        points: (N, 2) positions, in the track's driving order.
        arc: (N,) cumulative arc length at each point, starting at 0.
        length: the closed line's total length.
        speed: (N,) target speed at each point, units/s.
        heading_rate: (N,) signed curvature at each point, 1/units (positive = left).
    """

    points: np.ndarray
    arc: np.ndarray
    length: float
    speed: np.ndarray
    heading_rate: np.ndarray


def _racing_line(track: np.ndarray, config: ExpertConfig) -> RacingLine:
    """Relax the centre line towards minimum curvature, staying inside the road."""
    centre = track[:, 2:4]
    beta = track[:, 1]
    right = np.stack([np.cos(beta), np.sin(beta)], axis=1)  # gymnasium's road normal
    limit = TRACK_HALF_WIDTH - config.line_margin
    offset = np.zeros(len(track))
    for _ in range(config.line_iterations):
        points = centre + offset[:, None] * right
        midpoint = 0.5 * (np.roll(points, 1, axis=0) + np.roll(points, -1, axis=0))
        offset = np.clip(np.einsum("ij,ij->i", midpoint - centre, right), -limit, limit)
    points = centre + offset[:, None] * right

    segment = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)
    arc = np.concatenate([[0.0], np.cumsum(segment)[:-1]])
    # Menger curvature over neighbours two apart: robust to the uneven spacing.
    prev_p, next_p = np.roll(points, 2, axis=0), np.roll(points, -2, axis=0)
    a, b = points - prev_p, next_p - points
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    chord = np.linalg.norm(next_p - prev_p, axis=1)
    curvature = 2.0 * cross / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) * chord, 1e-9)
    speed = np.minimum(
        config.max_speed,
        np.sqrt(config.lateral_accel / np.maximum(np.abs(curvature), 1e-6)),
    )
    # Backward braking pass, twice round the loop so the start sees the end.
    n = len(points)
    for k in range(2 * n - 1, -1, -1):
        i, j = k % n, (k + 1) % n
        speed[i] = min(speed[i], math.sqrt(speed[j] ** 2 + 2 * config.braking_accel * segment[i]))
    return RacingLine(points, arc, float(segment.sum()), speed, curvature)


class PIDExpert:
    """Maps CarRacing's privileged simulator state to ``[steer, gas, brake]``.

    Args:
        config: gains and limits; ``ExpertConfig()`` drives best.

    Call it with the env (wrapped or not): ``action = expert(env)``.
    """

    def __init__(self, config: ExpertConfig | None = None) -> None:
        self.config = config or ExpertConfig()
        self._line: RacingLine | None = None
        self._track_key: tuple | None = None

    # -- state --------------------------------------------------------------
    def racing_line(self, env: gym.Env) -> RacingLine:
        """The racing line of the env's current track (cached per track)."""
        track = env.unwrapped.track
        key = (id(track), len(track), track[0])
        if key != self._track_key:
            self._line = _racing_line(np.asarray(track, dtype=np.float64), self.config)
            self._track_key = key
        assert self._line is not None
        return self._line

    @staticmethod
    def _nearest(line: RacingLine, position: np.ndarray, forward: np.ndarray, car) -> int:
        """Index of the racing-line point the car is at.

        A wheel on a tile names the stretch of track the car is on (tracks pass
        close to themselves, so a global search can jump); off the road, the
        nearest point whose direction agrees with the car's heading.
        """
        n = len(line.points)
        tiles = [t.idx for w in car.wheels for t in w.tiles]
        if tiles:
            centre = tiles[0]
            window = (np.arange(-6, 7) + centre) % n
        else:
            window = np.arange(n)
        d = line.points[window] - position
        dist = np.einsum("ij,ij->i", d, d)
        if not tiles:
            direction = np.roll(line.points, -1, axis=0)[window] - line.points[window]
            dist = dist + 1e6 * (direction @ forward < 0)
        return int(window[np.argmin(dist)])

    @staticmethod
    def _line_frame(line: RacingLine, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Unit direction of the line at ``index`` and the unit normal to its right."""
        direction = line.points[(index + 1) % len(line.points)] - line.points[index]
        direction = direction / max(float(np.linalg.norm(direction)), 1e-9)
        return direction, np.array([direction[1], -direction[0]])

    def _point_ahead(self, line: RacingLine, index: int, distance: float) -> np.ndarray:
        target_arc = (line.arc[index] + distance) % line.length
        j = int(np.searchsorted(line.arc, target_arc, side="right")) - 1
        k = (j + 1) % len(line.points)
        seg_len = (line.arc[k] if k else line.length) - line.arc[j]
        t = (target_arc - line.arc[j]) / max(seg_len, 1e-9)
        return line.points[j] + t * (line.points[k] - line.points[j])

    # -- control ------------------------------------------------------------
    def __call__(self, env: gym.Env) -> np.ndarray:
        """The expert's continuous action for the env's current state."""
        return self.label(env)[0]

    def label(self, env: gym.Env) -> tuple[np.ndarray, np.ndarray]:
        """The action and ``track_error`` at once: both need the car's place on the line, found once."""
        steer, index, line, speed = self._steer(env)
        gas, brake = self._pedals(env, index, line, speed)
        return np.array([steer, gas, brake], dtype=np.float32), self._track_error(env, index)

    def pedals(self, env: gym.Env) -> tuple[float, float]:
        """The speed loop alone (gas, brake): the cruise control of steering-only mode."""
        _, index, line, speed = self._steer(env)
        return self._pedals(env, index, line, speed)

    def track_error(self, env: gym.Env) -> np.ndarray:
        """``[cross_track, heading_error]`` against the road's centre line: units to the right
        of it (the road's half width is ``TRACK_HALF_WIDTH``) and radians, positive = left.

        The simulated "human" of HG-DAgger reads it (``dagger/methods.py``).
        """
        car = env.unwrapped.car
        theta = car.hull.angle
        forward = np.array([-math.sin(theta), math.cos(theta)])
        return self._track_error(env, self._nearest(self.racing_line(env), np.array(car.hull.position), forward, car))

    @staticmethod
    def _track_error(env: gym.Env, index: int) -> np.ndarray:
        car = env.unwrapped.car
        theta = car.hull.angle
        forward = np.array([-math.sin(theta), math.cos(theta)])
        position = np.array(car.hull.position)
        track = env.unwrapped.track
        n = len(track)
        centre, ahead = np.array(track[index][2:4]), np.array(track[(index + 1) % n][2:4])
        direction = (ahead - centre) / max(float(np.linalg.norm(ahead - centre)), 1e-9)
        normal_right = np.array([direction[1], -direction[0]])
        cross_track = float((position - centre) @ normal_right)
        heading = math.atan2(-float(forward @ normal_right), float(forward @ direction))
        return np.array([cross_track, heading], dtype=np.float32)

    def _steer(self, env: gym.Env) -> tuple[float, int, RacingLine, float]:
        cfg = self.config
        car = env.unwrapped.car
        hull = car.hull
        line = self.racing_line(env)
        theta = hull.angle
        forward = np.array([-math.sin(theta), math.cos(theta)])
        right = np.array([math.cos(theta), math.sin(theta)])
        position = np.array(hull.position)
        velocity = np.array(hull.linearVelocity)
        speed = float(np.hypot(*velocity))
        index = self._nearest(line, position, forward, car)

        if cfg.lateral == "pursuit":
            rear = position + REAR_AXLE_OFFSET * forward
            lookahead = cfg.lookahead_min + cfg.lookahead_time * speed
            target = self._point_ahead(line, index, lookahead)
            d = target - rear
            lateral, longitudinal = float(d @ right), float(d @ forward)
            alpha = math.atan2(lateral, max(longitudinal, 1e-3))
            wheel = math.atan(2.0 * WHEELBASE * math.sin(alpha) / max(math.hypot(*d), 1e-3))
            steer = cfg.steer_gain * wheel
            # Damp yaw against the line's own turning rate (heading_rate * speed).
            # Turning left faster than the line does calls for steering right.
            steer += cfg.yaw_damping * (hull.angularVelocity - line.heading_rate[index] * speed)
        else:
            direction, normal_right = self._line_frame(line, index)
            cross_track = float((position - line.points[index]) @ normal_right)  # positive = right of the line
            heading_error = math.atan2(float(forward @ normal_right), float(forward @ direction))
            steer = -(cfg.kp_cross * cross_track + cfg.kd_heading * heading_error)
        return float(np.clip(steer, -1.0, 1.0)), index, line, speed

    def _pedals(self, env: gym.Env, index: int, line: RacingLine, speed: float) -> tuple[float, float]:
        cfg = self.config
        car = env.unwrapped.car
        preview = max(1, int(round(cfg.speed_preview_time * speed / 3.5)))  # ~3.5 units per point
        idx = (index + np.arange(preview + 1)) % len(line.points)
        target = float(line.speed[idx].min())

        theta = car.hull.angle
        forward = np.array([-math.sin(theta), math.cos(theta)])
        ground = float(np.array(car.hull.linearVelocity) @ forward)
        if speed > target + cfg.speed_margin:
            slowest = min(w.omega * w.wheel_rad for w in car.wheels)
            locking = ground > 5.0 and slowest < cfg.abs_slip_limit * ground
            return 0.0, 0.0 if locking else cfg.brake_level
        gas = float(np.clip(cfg.gas_gain * (target - speed), 0.0, 1.0))
        rear = max(w.omega * w.wheel_rad for w in car.wheels[2:])
        if rear - ground > cfg.rear_slip_limit:
            gas = 0.0
        return gas, 0.0
