"""Think2Drive's reward (Eq. 8) for the RL environments (``rl.reward``; docs/think2drive-env.md).

``rl.reward`` is None or ``{kind: scenario}`` (the scenario's own reward, summed over the held
control steps: what every env had before this module) or ``{kind: think2drive, ...}``, the
keyword arguments of :class:`Think2DriveReward`. :func:`make_reward` builds it.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from drivelab.rl.observation import SPEED_SCALE, EnvConfigError
from drivelab.runs import to_plain
from drivelab.sim.base import world_to_ego
from drivelab.sim.record import StepRecorder

#: ``rl.reward.kind`` values
REWARD_KINDS = ("scenario", "think2drive")


class Think2DriveReward:
    """Think2Drive's Eq. 8 per policy step, with CaRL's terminal rewards (jkli-2/CaRL,
    ``carla_agent/think2drive_reward.py``; the paper gives the terms, not their constants).

    Shaped reward, measured once per policy step at its end::

        r = r_speed + alpha_travel * r_travel + alpha_deviation * p_deviation
                    + alpha_steer * c_steer
        r_speed     = 1 - |v - v_tgt| / speed_scale        v: ego speed (m/s)
        r_travel    = ds / travel_scale                    ds: route progress in the step (m)
        p_deviation = -d / d_max                           d: distance to the lane centre (m)
        c_steer     = -|steer_t - steer_{t-1}|             the applied steer in [-1, 1]

    * ``v_tgt``: CaRL's target speed. ``v_base = speed_multiplier * speed limit`` (the
      scenario's posted limit where it reports one, else the lane's), lowered near what is
      ahead: ``v_base * clip(D - stop, 0, ramp) / ramp`` for the nearest vehicle or solid
      object ahead (``stop = safety_distance``) and the nearest red stop line ahead
      (``stop = light_distance``), minimum over both. "Ahead" is ego-frame x > 0 within
      ``corridor`` m laterally (CaRL: within 2 m of the route ahead), ``D`` the longitudinal
      centre distance. ``ramp = slowdown_distance``, or ``headway * v_base`` when None
      (drivelab's: CaRL's fixed 12.5 m suits its 24 km/h cap, not 86 km/h; with the headway
      ramp an ego matching a leader's speed is rewarded for a ``headway``-second gap beyond
      the safety distance).
    * ``speed_scale`` None: ``v_base`` (CaRL divides by 7.5 m/s, about its ``v_base`` of
      6.7 m/s), so r_speed is 1 at the target and 0 stopped when the road is clear.
    * ``travel_scale`` None: normalised, ``v_base * dt`` (the route a policy step covers at
      ``v_base``), so r_travel is 1 at ``v_base`` whatever ``action_repeat`` and the limit; a
      number: metres / ``travel_scale`` (1.0: CaRL's raw metres, which at highway speed
      would outweigh every other term). ``alpha_travel`` 1/3 keeps CaRL's ratio of the two
      terms (it weights raw metres per 20 Hz tick by 1: 0.33 at its 6.7 m/s target). It
      also keeps speeding costly: above ``v_tgt`` the sum r_speed + alpha_travel * r_travel
      falls with v at 2/3 of r_speed's slope (with ``speed_scale = v_base``); at
      ``alpha_travel = 1`` it would be flat, no penalty for any speed above the target.
    * ``d``: the ego's lateral offset from its reference lane (the ``ego`` vector's, the nearest
      lane or route lane: :meth:`drivelab.sim.record.StepRecorder.reference_lane`).

    Terminal rewards *replace* the shaped reward on the step they happen, in CaRL's priority:
    ``failure_reward`` (-1) for a deviation beyond ``d_max`` (the episode is terminated) or
    the scenario's time limit (it stays truncated); ``collision_reward - |v| /
    collision_speed_scale`` (-1 - v, v normalised as the ``ego`` vector's speed, / 20 m/s) for
    a collision (vehicle or static) or a red light run (terminated); ``success_reward`` (+1)
    on the scenario's success. ``alpha_steer=0`` removes the steering cost exactly (the "w/o
    steering cost" brick).
    """

    def __init__(
        self,
        alpha_travel: float = 1.0 / 3.0,
        alpha_deviation: float = 2.0,
        alpha_steer: float = 0.5,
        d_max: float = 4.0,
        speed_multiplier: float = 0.8,
        speed_scale: float | None = None,
        travel_scale: float | None = None,
        safety_distance: float = 8.0,
        light_distance: float = 4.0,
        headway: float = 2.0,
        slowdown_distance: float | None = None,
        corridor: float = 2.0,
        failure_reward: float = -1.0,
        collision_reward: float = -1.0,
        collision_speed_scale: float = SPEED_SCALE,
        success_reward: float = 1.0,
    ):
        def number(name: str, value: Any, low: float | None, strict: bool = True) -> float:
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise EnvConfigError(f"rl.reward.{name}={value!r} must be a number") from None
            bad = not math.isfinite(v) or (low is not None and (v <= low if strict else v < low))
            if bad:
                bound = "" if low is None else f" {'>' if strict else '>='} {low}"
                raise EnvConfigError(f"rl.reward.{name}={value!r} must be finite{bound}")
            return v

        for name, value in (
            ("alpha_travel", alpha_travel),
            ("alpha_deviation", alpha_deviation),
            ("alpha_steer", alpha_steer),
        ):
            if number(name, value, None) < 0:
                raise EnvConfigError(
                    f"rl.reward.{name}={value}: a weight must be >= 0 (the terms carry their "
                    f"own signs; 0 removes the term)"
                )
        self.alpha_travel = float(alpha_travel)
        self.alpha_deviation = float(alpha_deviation)
        self.alpha_steer = float(alpha_steer)
        self.d_max = number("d_max", d_max, 0.0)
        self.speed_multiplier = number("speed_multiplier", speed_multiplier, 0.0)
        self.speed_scale = None if speed_scale is None else number("speed_scale", speed_scale, 0)
        self.travel_scale = (
            None if travel_scale is None else number("travel_scale", travel_scale, 0.0)
        )
        self.safety_distance = number("safety_distance", safety_distance, 0.0, strict=False)
        self.light_distance = number("light_distance", light_distance, 0.0, strict=False)
        self.headway = number("headway", headway, 0.0)
        self.slowdown_distance = (
            None
            if slowdown_distance is None
            else number("slowdown_distance", slowdown_distance, 0.0)
        )
        self.corridor = number("corridor", corridor, 0.0)
        self.failure_reward = number("failure_reward", failure_reward, None)
        self.collision_reward = number("collision_reward", collision_reward, None)
        self.collision_speed_scale = number("collision_speed_scale", collision_speed_scale, 0.0)
        self.success_reward = number("success_reward", success_reward, None)
        self.terms: dict[str, Any] = {}
        self._progress, self._steer, self._red_lights = 0.0, 0.0, 0

    # ------------------------------------------------------------------ episode

    def reset(self, env: Any) -> None:
        u = env.unwrapped
        self._progress = float(u.route_progress())
        self._steer = 0.0  # CaRL: the previous steer is 0 at an episode start
        self._red_lights = int(u.status().red_light)
        self.terms = {}

    def step(
        self, env: Any, action: Any, status: Mapping[str, Any], dt: float
    ) -> tuple[float, bool]:
        """The reward of one policy step of ``dt`` s that applied ``action``, and whether it
        ends the episode beyond what the scenario says (a deviation beyond ``d_max``, a red
        light run). ``status``: the step's last ``info["drivelab"]``. :attr:`terms` keeps the
        parts (for logs and tests)."""
        u = env.unwrapped
        ego = u.vehicle
        steer = float(np.clip(np.asarray(action, dtype=np.float64).reshape(2)[1], -1.0, 1.0))
        progress = float(u.route_progress())
        travelled = max(progress - self._progress, 0.0)
        self._progress = progress
        base = self.base_speed(env, status)
        target = self.target_speed(env, base)
        lane = StepRecorder.reference_lane(env)
        deviation = abs(float(lane.local_coordinates(ego.position)[1]))
        terms = self.shaped(
            float(ego.speed), target, base, travelled, deviation, steer, self._steer, dt
        )
        self._steer = steer
        red_lights = int(status.get("red_light", 0))
        ran_red = red_lights > self._red_lights
        self._red_lights = red_lights
        deviated = deviation > self.d_max
        collided = bool(status.get("crashed") or status.get("hit_static"))
        terminal, reward = None, terms["shaped"]
        if deviated or status.get("timed_out"):
            terminal, reward = ("deviation" if deviated else "timeout"), self.failure_reward
        elif collided or ran_red:
            terminal = "collision" if collided else "red_light"
            reward = self.collision_reward - abs(float(ego.speed)) / self.collision_speed_scale
        elif status.get("success"):
            terminal, reward = "success", self.success_reward
        self.terms = {**terms, "deviation_m": deviation, "terminal": terminal, "reward": reward}
        return float(reward), bool(deviated or ran_red)

    # ------------------------------------------------------------------ the terms

    def shaped(
        self,
        speed: float,
        target: float,
        base: float,
        travelled: float,
        deviation: float,
        steer: float,
        previous_steer: float,
        dt: float,
    ) -> dict[str, float]:
        """Eq. 8's terms (unweighted) and their weighted sum ``shaped``, from measurements."""
        speed_scale = self.speed_scale or max(base, 1e-6)
        travel_scale = self.travel_scale or max(base * dt, 1e-6)
        r_speed = 1.0 - abs(speed - target) / speed_scale
        r_travel = travelled / travel_scale
        p_deviation = -deviation / self.d_max
        c_steer = -abs(steer - previous_steer)
        shaped = r_speed + self.alpha_travel * r_travel + self.alpha_deviation * p_deviation
        if self.alpha_steer:  # alpha_steer = 0 drops the term exactly
            shaped += self.alpha_steer * c_steer
        return {
            "speed": r_speed,
            "travel": r_travel,
            "deviation": p_deviation,
            "steer": c_steer,
            "target_speed": target,
            "base_speed": base,
            "shaped": shaped,
        }

    def base_speed(self, env: Any, status: Mapping[str, Any]) -> float:
        """``speed_multiplier`` x the posted limit (the scenario's, else the reference
        lane's; highway-env's default 20 m/s where a lane has none)."""
        limit = status.get("speed_limit")
        if limit is None:
            limit = getattr(StepRecorder.reference_lane(env), "speed_limit", None)
        return self.speed_multiplier * float(SPEED_SCALE if limit is None else limit)

    def ramp(self, base: float) -> float:
        return self.slowdown_distance if self.slowdown_distance is not None else self.headway * base

    def slowed(self, base: float, distance: float, stop: float) -> float:
        """CaRL's target speed ``distance`` m (centres) behind something to stop ``stop`` m from."""
        ramp = self.ramp(base)
        if ramp <= 0.0:
            return base if distance > stop else 0.0
        return base * float(np.clip(distance - stop, 0.0, ramp)) / ramp

    def target_speed(self, env: Any, base: float) -> float:
        """``v_tgt``: ``base`` lowered for the nearest object and red stop line ahead."""
        u = env.unwrapped
        ego = u.vehicle
        pos, heading = np.asarray(ego.position, np.float64), float(ego.heading)
        target = base
        others = [v for v in u.road.vehicles if v is not ego]
        others += [o for o in getattr(u.road, "objects", []) if getattr(o, "solid", True)]
        if others:
            rel = world_to_ego(np.array([o.position for o in others], np.float64), pos, heading)
            ahead = (rel[:, 0] > 0.0) & (np.abs(rel[:, 1]) <= self.corridor)
            if ahead.any():
                nearest = float(rel[ahead, 0].min())
                target = min(target, self.slowed(base, nearest, self.safety_distance))
        signals = u.signals() if callable(getattr(u, "signals", None)) else []
        red = [s for s in signals if s.state == "red" and math.cos(s.heading - heading) > 0.0]
        if red:
            rel = world_to_ego(np.array([s.position for s in red], np.float64), pos, heading)
            ahead = (rel[:, 0] > 0.0) & (np.abs(rel[:, 1]) <= self.corridor)
            if ahead.any():
                nearest = float(rel[ahead, 0].min())
                target = min(target, self.slowed(base, nearest, self.light_distance))
        return float(target)


def make_reward(config: Mapping[str, Any] | None) -> Think2DriveReward | None:
    """``rl.reward`` -> None (the scenario's own reward) or a :class:`Think2DriveReward`."""
    config = to_plain(config)
    if config is None:
        return None
    if not isinstance(config, Mapping):
        raise EnvConfigError(
            f"rl.reward must be a mapping {{kind: scenario}} or {{kind: think2drive, ...}}, "
            f"got {config!r}"
        )
    kwargs = dict(config)
    kind = kwargs.pop("kind", "scenario")
    if kind not in REWARD_KINDS:
        raise EnvConfigError(f"rl.reward.kind={kind!r}: choose one of {list(REWARD_KINDS)}")
    if kind == "scenario":
        if kwargs:
            raise EnvConfigError(
                f"rl.reward.kind=scenario takes no arguments, got {sorted(kwargs)}; the "
                f"scenario's reward is configured by the scenario (env.overrides)"
            )
        return None
    valid = list(inspect.signature(Think2DriveReward).parameters)
    unknown = sorted(set(kwargs) - set(valid))
    if unknown:
        raise EnvConfigError(
            f"rl.reward (think2drive) has unknown keys {unknown}; valid keys: {valid}"
        )
    return Think2DriveReward(**kwargs)
