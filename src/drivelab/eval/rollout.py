"""Closed-loop rollouts: one worker drives ``eval.batch_envs`` episodes in lockstep.

Every step each live episode records its observation, the agents act, and each env steps;
an episode that ends leaves the batch. Model agents that share one checkpoint act through
:meth:`drivelab.eval.agent.ModelAgent.act_batch`: one ``encode`` and one ``plan`` call for the
whole batch (RL policies through :meth:`~drivelab.eval.agent.StatePolicyAgent.act_batch`: one
decision call for the agents whose step decides), because a small model's batch-1 forward
right after a simulator step is mostly torch's fixed cost per call (docs/closed-loop.md
"Speed"). Episodes stay independent: each has its own env, seed, feature buffer, plan and
PID, so ``batch_envs=1`` is one episode at a time and any other batch size gives the same
episodes up to float rounding in the model.
The reference agents (expert, oracle) act one by one.

Cost accounting (each episode's ``agent_cpu_s``, ``sim_cpu_s``, ``observe_cpu_s``; eval.json's
``agent_cpu_over_sim``), in this process's CPU time: the agent is everything from the
recorded step to the action (its ``act``, or its equal share of one ``act_batch`` call:
input conversion, encode, plan, feature buffer, held-plan re-timing, PID); the simulator is
``env.step`` alone (physics, traffic, the scenario's checks); the observation is the
recorder's step record (the camera frame rendered, ego state, goal), the sensor, on
neither side. Logging extras and GIF frames is on none of them.
"""

from __future__ import annotations

import importlib
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from drivelab.eval.agent import ExpertAgent, ModelAgent, PolicyAgent, WaypointOracle
from drivelab.eval.gifs import GifRecorder
from drivelab.sim.control import PIDController
from drivelab.sim.record import StepRecorder, sensor_recorder
from drivelab.sim.suite import SCENARIOS, make_env

_AGENT_CACHE: dict[str, Any] = {}


def build_agent(kind: str, settings: dict[str, Any]) -> Any:
    """The agent for ``kind`` (its module cached per worker process: checkpoints load once,
    and the agents of one lockstep batch share the model)."""
    controller = PIDController(**settings["controller"])
    if kind == "factory":  # an outside agent (e.g. bench/sac.py's SB3 policy): "module:function"
        module, _, name = str(settings["agent_factory"]).partition(":")
        return getattr(importlib.import_module(module), name)(settings)
    if kind == "expert":
        return ExpertAgent()
    if kind == "oracle":
        return WaypointOracle(controller, horizon=settings["spec"]["horizon"])
    overrides = settings.get("planner_overrides") or {}
    key = f"{kind}:{settings.get('ckpt')}:{sorted(overrides.items())}"
    if key not in _AGENT_CACHE:
        if kind == "checkpoint":
            # local (import cost): Lightning, seconds; collection and expert/oracle evaluation
            # workers import this module and never load a checkpoint
            from drivelab.training.checkpoint import load_model

            _AGENT_CACHE[key] = load_model(settings["ckpt"], overrides)
        else:  # constant_velocity: the reference planner plugin behind the same Agent
            # local (import cost): Lightning, as load_model above
            from drivelab.training.imitation import ImitationModule

            # it ignores the image: the top-down one, whatever camera data.spec.sensor names
            spec = {
                k: v for k, v in settings["spec"].items() if k not in ("sensor", "sensor_settings")
            }
            _AGENT_CACHE[key] = ImitationModule(
                model=settings["reference_model"], spec=spec, optimizer={}
            ).eval()
    module = _AGENT_CACHE[key]
    if getattr(module, "acts", False):  # an RL policy: it sets the action itself
        return PolicyAgent(module)
    return ModelAgent(module, controller, plan_every=settings.get("plan_every", 1))


class Episode:
    """One episode of a lockstep batch: its env, agent, recorder, logs and own time."""

    def __init__(
        self, kind: str, scenario: str, seed: int, settings: dict[str, Any], gif: bool | str = False
    ):
        self.kind, self.scenario, self.seed = kind, scenario, int(seed)
        self.name = f"{scenario}-{self.seed:06d}"
        #: the annotated GIF (drivelab.eval.gifs), saved as gifs/<gif_name>.gif; ``gif`` a
        #: string names the file (the worst episode's ``<episode>-worst``)
        self.gif = (
            GifRecorder(self.name, kind, horizon=int(settings["spec"]["horizon"])) if gif else None
        )
        self.gif_name = gif if isinstance(gif, str) else self.name
        # eval.env_overrides for this scenario (validated by drivelab.evaluate): highway-env
        # config keys over the scenario's default_config()
        self.env = make_env(scenario, config=(settings.get("env_overrides") or {}).get(scenario))
        self.agent = build_agent(kind, settings)
        # the camera the agent's model sees (its checkpoint's spec.sensor and camera settings);
        # none for a model agent whose planner reads no frame (constant velocity)
        sensors = sensor_recorder(getattr(self.agent, "spec", None))
        if not getattr(self.agent, "encodes", True):
            sensors = {"sensors": ()}
        self.recorder = StepRecorder(**settings.get("recorder", {}), bev=False, **sensors)
        self._no_action = np.zeros(2, np.float32)  # the recorder's action field (unused here)
        self.extras: list[dict[str, np.ndarray]] = []
        self.motion: list[tuple[float, ...]] = []
        self.reward, self.steps, self.info, self.done = 0.0, 0, {}, False
        #: seconds spent on this episode: its recording, env steps and GIF frames, plus its
        #: share of each batched agent call (the call's time over the agents in it)
        self.seconds = 0.0
        #: CPU seconds of this process in the agent (its share of batched calls), in
        #: ``env.step`` and in the recorder: the in-situ agent cost per simulator step
        #: (eval.json; the module docstring says what each holds)
        self.agent_cpu, self.sim_cpu, self.observe_cpu = 0.0, 0.0, 0.0

    def start(self) -> None:
        started = time.perf_counter()
        self.env.reset(seed=self.seed)
        self.agent.reset(self.env)
        self.seconds += time.perf_counter() - started

    def observe(self) -> dict[str, np.ndarray]:
        started, cpu = time.perf_counter(), time.process_time()
        record = (
            self.recorder.record(self.env, self._no_action) if self.agent.needs_observation else {}
        )
        self.observe_cpu += time.process_time() - cpu
        self.seconds += time.perf_counter() - started
        return record

    def step(self, action: np.ndarray) -> None:
        """Log this step's planner extras and ego motion, then step the env."""
        started = time.perf_counter()
        action = np.asarray(action, np.float32)
        if self.agent.extras:
            self.extras.append(
                {
                    **self.agent.extras,
                    "planned": np.asarray(getattr(self.agent, "planned", True), bool),
                }
            )
            ego = self.env.unwrapped.vehicle  # logged ego motion, for behavioural phases (Fig. 4)
            self.motion.append((*ego.position, ego.heading, ego.speed, *action))
        if self.gif is not None:
            self.gif.capture(self.env, self.agent, self.steps, self.info)
        cpu = time.process_time()
        _, r, terminated, truncated, self.info = self.env.step(action)
        self.sim_cpu += time.process_time() - cpu
        self.reward += float(r)
        self.steps += 1
        self.done = bool(terminated or truncated)
        if self.done and self.gif is not None:
            self.gif.finish(self.env, self.agent, self.steps, self.info)
        self.seconds += time.perf_counter() - started

    def close(self) -> None:
        self.env.close()

    def summary(self, out_dir: str | None = None, extras: bool = True) -> dict[str, Any]:
        """The episode's summary (ScenarioStatus facts + reward, time); writes its extras
        ``.npz`` (unless ``extras`` is False) and GIF under ``out_dir``."""
        status = dict(self.info.get("drivelab", {}))
        status.pop("extras", None)
        if out_dir and extras and self.extras:
            keys = sorted(set().union(*self.extras))
            arrays = {
                k.replace("/", "__"): np.stack([e[k] for e in self.extras if k in e]) for k in keys
            }
            # x, y, heading, speed, acc, steer
            arrays["ego_motion"] = np.asarray(self.motion, np.float32)
            Path(out_dir, "extras").mkdir(parents=True, exist_ok=True)
            np.savez_compressed(Path(out_dir, "extras", f"{self.name}.npz"), **arrays)
        summary = {
            "episode": self.name,
            "agent": self.kind,
            "scenario": self.scenario,
            "ability": SCENARIOS[self.scenario].ability,
            "seed": self.seed,
            "steps": self.steps,
            "reward": self.reward,
            "wall_time": round(self.seconds, 3),
            "agent_cpu_s": round(self.agent_cpu, 4),
            "sim_cpu_s": round(self.sim_cpu, 4),
            "observe_cpu_s": round(self.observe_cpu, 4),
            **status,
        }
        if out_dir and self.gif is not None:
            Path(out_dir, "gifs").mkdir(parents=True, exist_ok=True)
            self.gif.write(Path(out_dir, "gifs", f"{self.gif_name}.gif"), summary)
        return summary


def _act(live: list[Episode], records: list[dict[str, np.ndarray]]) -> list[np.ndarray]:
    """The live episodes' actions: one batched call (the agent class's ``act_batch``: a
    ModelAgent's or an RL policy's) when their agents are of one class and share one model."""
    agents = [e.agent for e in live]
    started, cpu = time.perf_counter(), time.process_time()
    lead = type(agents[0])
    if (
        len(agents) > 1
        and hasattr(lead, "act_batch")
        and all(type(a) is lead and a.model is agents[0].model for a in agents)
    ):
        actions = lead.act_batch(agents, [e.env for e in live], records)
        share = (time.perf_counter() - started) / len(live)
        cpu_share = (time.process_time() - cpu) / len(live)
        for e in live:
            e.seconds += share
            e.agent_cpu += cpu_share
        return actions
    actions = []
    for e, record in zip(live, records, strict=True):
        t0, c0 = time.perf_counter(), time.process_time()
        actions.append(e.agent.act(e.env, record))
        e.seconds += time.perf_counter() - t0
        e.agent_cpu += time.process_time() - c0
    return actions


def lockstep_batches(jobs: Sequence[Any], batch_envs: int, workers: int = 1) -> list[list[Any]]:
    """Split ``jobs`` into lockstep batches of at most ``batch_envs``, at least one per worker
    (while there are jobs); a stride through the scenario-ordered jobs mixes scenarios, and
    so episode lengths, in every batch."""
    if int(batch_envs) < 1:
        raise ValueError(
            f"eval.batch_envs={batch_envs}: it counts the episodes one worker "
            "drives in lockstep and must be >= 1 (1: one at a time)."
        )
    jobs = list(jobs)
    if not jobs:
        return []
    n = max(min(max(1, int(workers)), len(jobs)), math.ceil(len(jobs) / int(batch_envs)))
    return [jobs[i::n] for i in range(n)]


def run_episodes(
    kind: str,
    jobs: Sequence[tuple[str, int, bool | str]],
    settings: dict[str, Any],
    out_dir: str | None = None,
    extras: bool = True,
) -> list[dict[str, Any]]:
    """Drive ``jobs`` (scenario, seed, gif: False, True or the GIF's name) in lockstep; their
    summaries, in job order (``extras``: also write each episode's extras ``.npz``)."""
    episodes: list[Episode] = []
    try:
        for scenario, seed, gif in jobs:
            episodes.append(Episode(kind, scenario, seed, settings, gif))
        for e in episodes:
            e.start()
        live = list(episodes)
        while live:
            records = [e.observe() for e in live]
            for e, action in zip(live, _act(live, records), strict=True):
                e.step(action)
            live = [e for e in live if not e.done]
    finally:
        for e in episodes:
            e.close()
    return [e.summary(out_dir, extras) for e in episodes]


def run_episode(
    kind: str,
    scenario: str,
    seed: int,
    settings: dict[str, Any],
    out_dir: str | None = None,
    gif: bool = False,
) -> dict[str, Any]:
    """One closed-loop episode on its own; returns its summary."""
    return run_episodes(kind, [(scenario, seed, gif)], settings, out_dir)[0]
