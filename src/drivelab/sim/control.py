"""Waypoints -> highway-env ContinuousAction: TransFuser's PID controller ported to highway-env.

TEX-Drive (Sec. 4.1) drives its 2 Hz, 4-step waypoints with "the well-tuned PID parameters
proposed in TransFuser": longitudinal K_P 5.0, K_I 0.5, K_D 1.0; lateral K_P 0.75, K_I 0.75,
K_D 0.3; a control buffer of 40; throttle <= 0.75, "braking" 0.4, brake ratio 1.1. The
controller they come from (``autonomousvision/transfuser`` ``team_code_transfuser/model.py``
``control_pid``, and ``carla_garage`` ``team_code/transfuser_utils.py`` ``PIDController``)
works like this:

* a PID keeps a window of the last ``n`` errors (pre-filled with zeros); I is the window
  **mean**, D the last difference, output ``kp*e + ki*I + kd*D``;
* desired speed = distance between the first two waypoints / their 0.5 s spacing;
* brake if desired speed < ``brake_speed`` (0.4 m/s -- the "0.4" TEX-Drive calls the
  braking limit is this threshold in TransFuser's code) or speed / desired > ``brake_ratio``;
* throttle = clip(speed PID(clip(desired - speed, 0, 0.25)), 0, 0.75), 0 while braking;
* steering = turn PID(angle to the aim point / 90 deg), the aim point being the first
  waypoint at least 2.25 m (desired < 5.5 m/s) or 3 m away; the angle is forced to 0 while
  braking or standing.

Why it cannot be used verbatim, and what :class:`PIDController` changes (each is also noted
beside the code):

1. **Longitudinal units.** CARLA's throttle is a pedal acting through engine lag and drag;
   highway-env's ``acc`` in [-1, 1] is an acceleration of +-5 m/s^2 applied at once to a
   pure integrator (``speed += a * dt``, no drag). With TransFuser's K_P = 5 per m/s the
   10 Hz loop pole is ``1 - 5 * 5 m/s^2 * 0.1 s = -1.5``: unstable, so the saturated command
   bangs between its limits (measured with TransFuser's gains: +-0.37 m/s speed ripple and
   a mean |change of acc| of 1.46 per step, against 0.003 with the defaults). The PID
   therefore runs on the *unclipped, signed* speed error (TransFuser's 0.25 m/s clip made
   it a relay) and its gains are TransFuser's divided by 20 (default 0.25, 0.025, 0.05):
   the same P:I:D proportions, a well-damped 0.8 s speed time constant. Its output is
   clipped to [-max_brake, max_throttle]: signed, because nothing but the controller slows a
   highway-env car down (TransFuser coasts inside the 10 % band, drag does the rest).
2. **Braking.** When the brake rule fires the command is full brake ``-max_brake``
   (TransFuser's brake = 1), limited to ``-speed / dt`` so that the car stops at 0 instead of
   reversing (highway-env integrates speed through zero), and the speed PID is fed 0 so its
   integrator does not wind up. The ratio rule compares the speed with the plan's speed
   *now* (:meth:`PIDController.planned_speed_now`), not with the desired speed: that one is
   the speed 0.75 s ahead, which anticipates CARLA's actuator lag, and highway-env has none.
   Against it the rule fires on every planned deceleration above ~0.13 v per second
   (2.7 m/s^2 at 20 m/s) and the full-brake pulses stop the car 5.8 m / 7.7 m short of a
   2 / 3 m/s^2 planned stop from 20 m/s; against the speed now it stops within 0.5 m, and
   a 25 -> 15 m/s slow-down at 3 m/s^2 tracks the planned position within 0.6 m (0.75 m).
   With 0.5 m of waypoint noise it fires on 7 of 200 steps (18 with TransFuser's rule).
3. **Lateral units and vehicle model.** TransFuser maps angle/90 deg to a CARLA steer whose
   1.0 is the car's own maximum wheel angle. Here steer 1.0 is pi/4 rad and the kinematic
   bicycle turns with curvature ``2 sin(beta) / L`` (``beta = atan(tan(delta) / 2)``,
   L = 5 m, ``vehicle/kinematics.py``). The lateral error is therefore the pure-pursuit
   wheel angle that reaches the aim point on this model (:meth:`PIDController.pursuit_steer`),
   normalised by pi/4: with K_P = 1 and no I/D the controller *is* pure pursuit.
   Default lateral gains: **1.0, 0.0, 0.0**. TransFuser's 0.75 / 0.75 / 0.3 remain
   available as arguments, but on this error they are worse: their I is a 2 s window *mean*,
   so at steady state it adds ``ki`` to the proportional gain (1.5 x the needed steering)
   and lags; there is no steering bias or tyre slip in highway-env for an integral to
   remove. Measured (10 Hz, waypoints on the lane centre, max |offset| after 5 s):
   curve R = 100 m at 20 m/s 0.10 m (pure pursuit) vs 0.20 m (TransFuser gains); R = 20 m
   at 8 m/s 0.08 vs 0.26 m; straight road from a 0.5 m offset both settle below 0.05 m.
4. **Rate.** TransFuser's 40-frame window is 2 s at CARLA's 20 Hz; drivelab controls at
   10 Hz, so ``buffer`` = 20 steps keeps 2 s. D is a per-step difference, so a K_D ported
   from 20 Hz should be halved to keep its gain per second (the longitudinal 1.0 / 20 is
   not halved: it is 0.05 of a loop whose I and D barely matter here).
5. **Sign.** drivelab waypoints have y to the left; highway-env steer + turns right (toward
   +y world), so the steering command is negated.
6. **Steering while braking.** TransFuser zeroes the angle whenever it brakes; at highway
   speed in a curve that drives straight off the road, so here the angle is zeroed only when
   standing (speed < ``stand_speed``) or stopping (desired speed < ``brake_speed``, when the
   collapsed waypoints carry no direction).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

#: highway-env ContinuousAction ranges (``highway_env/envs/common/action.py``)
ACC_RANGE = 5.0  # m/s^2 at |acc| = 1
STEER_RANGE = math.pi / 4  # rad at |steer| = 1
#: highway-env Vehicle.LENGTH: the bicycle model turns about L / 2 (``vehicle/kinematics.py``)
VEHICLE_LENGTH = 5.0


class PID:
    """TransFuser's PID: error window of ``n`` pre-filled with zeros, I = window mean,
    D = last difference (carla_garage ``transfuser_utils.PIDController``)."""

    def __init__(self, kp: float, ki: float, kd: float, n: int):
        if n < 2:
            raise ValueError(f"PID window n must be >= 2, got {n}")
        self.kp, self.ki, self.kd, self.n = float(kp), float(ki), float(kd), int(n)
        self.window: deque[float] = deque([0.0] * self.n, maxlen=self.n)

    def reset(self) -> None:
        self.window = deque([0.0] * self.n, maxlen=self.n)

    def step(self, error: float) -> float:
        self.window.append(float(error))
        integral = sum(self.window) / self.n
        derivative = self.window[-1] - self.window[-2]
        return self.kp * error + self.ki * integral + self.kd * derivative


class PIDController:
    """Ego-frame waypoints ``[H, 2]`` (x forward, y left; waypoint k at ``(k+1) * waypoint_dt``)
    and the current speed -> ContinuousAction ``[acc, steer]`` in [-1, 1].

    Every number is a constructor argument (they are YAML arguments); the defaults are
    TransFuser's (TEX-Drive Sec. 4.1) adapted as the module docstring explains.

    Args:
        long_kp, long_ki, long_kd: speed PID on ``desired - speed`` (m/s) -> normalised acc;
            TransFuser's 5.0 / 0.5 / 1.0 divided by 20 (adaptation 1).
        lat_kp, lat_ki, lat_kd: turn PID on the pure-pursuit wheel angle / ``STEER_RANGE``;
            1 / 0 / 0 is exact pure pursuit; TransFuser's 0.75 / 0.75 / 0.3 (0.15 at 10 Hz)
            cut curves by 0.1-0.2 m more (adaptations 3, 4).
        buffer: PID window in control steps (TransFuser 40 at 20 Hz = 2 s -> 20 at 10 Hz).
        max_throttle: upper clip of the acc command (TransFuser clip_throttle 0.75).
        max_brake: acc magnitude of a full brake and lower clip of the speed PID (1.0 =
            -5 m/s^2, TransFuser's binary brake).
        brake_speed: desired speed (m/s) below which the car brakes (TransFuser 0.4).
        brake_ratio: brake when speed > brake_ratio * the plan's speed now (TransFuser 1.1,
            against the desired speed; adaptation 2).
        aim_distance_slow, aim_distance_fast, aim_speed_threshold: the aim point is the first
            waypoint at least ``aim_distance_*`` metres away, the slow one when the desired
            speed is below the threshold (TransFuser 2.25 m, 3.0 m, 5.5 m/s).
        waypoint_dt: seconds between waypoints (2 Hz labels: 0.5).
        control_dt: seconds between calls (drivelab's 10 Hz: 0.1); used to stop at 0 m/s.
        wheelbase: highway-env's bicycle length L (its ``Vehicle.LENGTH``).
        stand_speed: below this speed (m/s) the steering error is zeroed (TransFuser 0.01).
    """

    def __init__(
        self,
        long_kp: float = 0.25,
        long_ki: float = 0.025,
        long_kd: float = 0.05,
        lat_kp: float = 1.0,
        lat_ki: float = 0.0,
        lat_kd: float = 0.0,
        buffer: int = 20,
        max_throttle: float = 0.75,
        max_brake: float = 1.0,
        brake_speed: float = 0.4,
        brake_ratio: float = 1.1,
        aim_distance_slow: float = 2.25,
        aim_distance_fast: float = 3.0,
        aim_speed_threshold: float = 5.5,
        waypoint_dt: float = 0.5,
        control_dt: float = 0.1,
        wheelbase: float = VEHICLE_LENGTH,
        stand_speed: float = 0.01,
    ):
        if waypoint_dt <= 0 or control_dt <= 0 or wheelbase <= 0:
            raise ValueError("waypoint_dt, control_dt and wheelbase must be positive")
        if not (0 < max_throttle <= 1 and 0 < max_brake <= 1):
            raise ValueError("max_throttle and max_brake must lie in (0, 1]")
        self.speed_pid = PID(long_kp, long_ki, long_kd, buffer)
        self.turn_pid = PID(lat_kp, lat_ki, lat_kd, buffer)
        self.max_throttle, self.max_brake = float(max_throttle), float(max_brake)
        self.brake_speed, self.brake_ratio = float(brake_speed), float(brake_ratio)
        self.aim_distance_slow, self.aim_distance_fast = aim_distance_slow, aim_distance_fast
        self.aim_speed_threshold = float(aim_speed_threshold)
        self.waypoint_dt, self.control_dt = float(waypoint_dt), float(control_dt)
        self.wheelbase, self.stand_speed = float(wheelbase), float(stand_speed)
        #: diagnostics of the last call (desired speed, brake flag, aim point, errors)
        self.info: dict[str, float | bool] = {}

    def reset(self) -> None:
        """Clear both PID windows (call at every episode start)."""
        self.speed_pid.reset()
        self.turn_pid.reset()
        self.info = {}

    def desired_speed(self, waypoints: np.ndarray) -> float:
        """Speed (m/s) of the first waypoint segment: |wp1 - wp0| / waypoint_dt (TransFuser
        2022 for 2 Hz waypoints); a single waypoint uses its distance from the ego."""
        if len(waypoints) >= 2:
            return (
                math.hypot(waypoints[1][0] - waypoints[0][0], waypoints[1][1] - waypoints[0][1])
                / self.waypoint_dt
            )
        return math.hypot(waypoints[0][0], waypoints[0][1]) / self.waypoint_dt

    def planned_speed_now(self, waypoints: np.ndarray) -> float:
        """The plan's speed at t = 0, the reference of the brake-ratio rule (adaptation 2):
        the first two segment speeds v0 = |wp0| / dt and v1 = |wp1 - wp0| / dt are the
        speeds at 0.25 s and 0.75 s, so ``1.5 v0 - 0.5 v1`` extrapolates to now; never
        below v0, which keeps noisy plans from triggering it."""
        v0 = math.hypot(waypoints[0][0], waypoints[0][1]) / self.waypoint_dt
        if len(waypoints) < 2:
            return v0
        return max(v0, 1.5 * v0 - 0.5 * self.desired_speed(waypoints))

    def pursuit_steer(self, aim: np.ndarray) -> float:
        """Wheel angle / STEER_RANGE that puts highway-env's bicycle on the arc through
        ``aim`` (ego frame, y left; + = left): pure pursuit for this model, adaptation 3.

        The car's centre moves along ``heading + beta``, beta = atan(tan(delta) / 2) the slip
        angle of the steering being commanded, on an arc of curvature 2 sin(beta) / L. The arc
        through a point at distance l_d and body angle alpha has curvature
        2 sin(alpha - beta) / l_d, so beta solves L sin(alpha - beta) = l_d sin(beta):
        ``tan(beta) = L sin(alpha) / (l_d + L cos(alpha))``. (Measuring alpha from the body
        axis instead oversteers by beta: 0.3 m of offset on a 100 m-radius curve at 20 m/s.)
        """
        dist = math.hypot(aim[0], aim[1])
        if dist < 1e-6:
            return 0.0
        alpha = math.atan2(float(aim[1]), float(aim[0]))
        beta = math.atan2(self.wheelbase * math.sin(alpha), dist + self.wheelbase * math.cos(alpha))
        beta = max(-math.atan(0.5), min(math.atan(0.5), beta))  # reachable with |delta|<=pi/4
        return math.atan(2.0 * math.tan(beta)) / STEER_RANGE

    def __call__(self, waypoints: np.ndarray, speed: float) -> np.ndarray:
        """One control step: ``[acc, steer]`` (float32, in [-1, 1], highway-env signs)."""
        arr = np.asarray(waypoints).reshape(-1, 2)
        if arr.dtype.kind != "f":
            arr = arr.astype(np.float64)
        # Python floats (float32 -> float is exact): scalar math on 4 points, and the finite
        # check, beat numpy calls per step (each costs microseconds after a simulator step)
        wp = arr.tolist()
        if not wp or not all(math.isfinite(v) for p in wp for v in p):
            raise ValueError(f"waypoints must be a finite [H, 2] array, got {arr.shape}")
        speed = float(speed)
        v_des = self.desired_speed(wp)
        stopping = v_des < self.brake_speed
        brake = stopping or speed > self.brake_ratio * self.planned_speed_now(wp)

        # longitudinal (adaptations 1, 2)
        if brake:
            self.speed_pid.step(0.0)  # keep the integrator from winding up while braking
            acc = -self.max_brake
        else:
            acc = self.speed_pid.step(v_des - speed)
            acc = min(self.max_throttle, max(-self.max_brake, acc))
        if acc < 0:  # never brake below 0 m/s: highway-env would drive backwards
            acc = max(acc, -max(speed, 0.0) / (self.control_dt * ACC_RANGE))

        # lateral (adaptations 3-6)
        aim_d = (
            self.aim_distance_slow if v_des < self.aim_speed_threshold else self.aim_distance_fast
        )
        aim = next((p for p in wp if math.hypot(p[0], p[1]) >= aim_d), wp[-1])
        error = 0.0 if (speed < self.stand_speed or stopping) else self.pursuit_steer(aim)
        steer_left = self.turn_pid.step(error)
        steer = -min(1.0, max(-1.0, steer_left))  # highway-env: + steers right (adaptation 5)

        self.info = {
            "desired_speed": v_des,
            "brake": brake,
            "aim_x": float(aim[0]),
            "aim_y": float(aim[1]),
            "steer_error": error,
            "speed_error": v_des - speed,
        }
        return np.array([acc, steer], dtype=np.float32)

    step = control = __call__
