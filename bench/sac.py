"""``python -m bench.sac [--steps N] [--seeds S ...] [--env NAME | --scenarios ...] [--quick]
[--out FILE]``: drivelab's SAC beside stable-baselines3's, trained and evaluated in one run.

Needs the bench extra (``pip install -e ".[bench]"``: stable-baselines3). Both sides get:

- the same environment: :class:`drivelab.rl.envs.DrivingEnv` on ``--env``'s scenarios
  (``env/<env>.yaml`` of conf/ or of a plugin's config folder on the search path:
  ``action_repeat``, ``neighbours``; ``--scenarios`` replaces its list).
  SB3 reads it through :class:`FlatState`, which flattens exactly the vector drivelab's SAC
  builds from the state (``SACPlanner.state``: concat[neighbours ``M x 5`` row-major, goal,
  ego]; tests/test_bench_sac.py checks the two are equal). Except where the env's one
  scenario wraps a stock highway-env env (its class's ``STOCK_ENV_ID``: ``--env
  highway_fast``, plugin drivelab-highway, wraps ``highway-fast-v0``): there SB3 trains on
  that stock env, as an SB3 user would (``--sb3-env stock``, the default ``auto``;
  ``--sb3-env drivelab`` keeps the DrivingEnv), made with :func:`stock_config`: highway-env's
  own observation (highway-fast-v0: Kinematics, 5 vehicles, relative, normalised) and reward
  (speed, right lane, collision), ContinuousAction as drivelab's, and drivelab's rates (10 Hz
  simulation, one decision every ``action_repeat`` steps), so both sides decide at the same
  rate in the same world (the scenario is the stock env step for step:
  plugins/drivelab-highway/tests). In the evaluator SB3's policy then reads that stock
  observation of the scenario's env (:class:`StockSB3Agent`), on the same episodes;
- the same networks and hyper-parameters (:data:`HYPER`): MLPs [256, 256] for the actor and
  both critics, gamma 0.98, batch 256, replay 1e5, tau 0.005, 1000 uniform random steps
  before the first update, one gradient update per env transition, initial temperature
  exp(-3) tuned toward the target entropy -2, Adam at one learning rate (SB3 has one for all
  its optimisers, so drivelab's actor, critic and temperature rates are set to it), one torch
  thread;
- the same budget (``--steps`` env transitions) and seeds.

drivelab trains through its entry point, ``python -m drivelab.rl ... evaluate=false`` (a
subprocess; ``logger=csv``), with its default 2 asynchronous env workers (the envs step
while the updates run: drivelab.training.reinforcement). SB3 runs its default single env
(``sb3``: DummyVecEnv, as SB3 wraps a plain env) and, with ``--sides drivelab sb3 sb3_subproc2``
(not by default: the run takes half as long again), SubprocVecEnv with 2 workers and 2
gradient steps per vector step (still one update per transition).

The sides train round-robin, in turns of ``--slice`` seconds, the others paused meanwhile
(drivelab's process group is stopped with SIGSTOP and continued; SB3's ``learn`` runs in
chunks of steps, continued): on a shared machine whose load changes by the minute, all
sides see the same load. Speed is env transitions per second of a side's own time (its
pauses left out), evaluation and start-up excluded: over the step loop
(``env_steps_per_s``, first step to last) and over the learning phase after
``learning_starts`` (``learning_steps_per_s``); medians over seeds.

Every trained policy is then driven by drivelab's evaluator
(:func:`drivelab.commands.evaluate.evaluate`) on the same episodes (``--episodes`` per scenario from
seed ``--first-seed``): drivelab's checkpoint as ``checkpoint``, SB3's zip through the evaluator's
``factory`` agent
(:func:`sb3_agent`: :class:`SB3Agent` mirrors :class:`drivelab.eval.agent.PolicyAgent`;
:func:`sb3_stock_agent` for a policy trained on a stock env). Per side:
success / crash / overtime rates, driving score, average reward; between sides, the paired
per-episode differences (same scenario and seed) with a 95% bootstrap interval
(:func:`drivelab.stats.paired_bootstrap`, training seeds as its first stage).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401 - registers highway-env's ids (highway-fast-v0) with gymnasium
import numpy as np

from drivelab.eval.agent import StatePolicyAgent
from drivelab.schema import SIM_HZ
from drivelab.sim.base import BASE_CONFIG
from drivelab.sim.suite import SCENARIOS

REPO = Path(__file__).resolve().parent.parent
SIDES = ("drivelab", "sb3", "sb3_subproc2")
#: what both sides train with (module docstring); ``lr`` is every optimiser's Adam rate
HYPER: dict[str, Any] = {
    "hidden": [256, 256],
    "gamma": 0.98,
    "batch_size": 256,
    "buffer_size": 100_000,
    "tau": 0.005,
    "learning_starts": 1000,
    "lr": 3e-4,
    "init_log_alpha": -3.0,
    "target_entropy": -2.0,
    "updates_per_transition": 1,
    "torch_threads": 1,
}


# ---------------------------------------------------------------------- the shared state
def flat_state(obs: Mapping[str, np.ndarray]) -> np.ndarray:
    """concat[neighbours (``M x 5`` row-major), goal, ego] along the last axis: the vector
    drivelab's SAC reads (``SACPlanner.state`` of the kinematics token, goal and ego);
    leading batch dims are kept."""
    n = np.asarray(obs["neighbours"], np.float32)
    lead = n.shape[:-2]
    return np.concatenate(
        [
            n.reshape(*lead, -1),
            np.asarray(obs["goal"], np.float32),
            np.asarray(obs["ego"], np.float32),
        ],
        axis=-1,
    )


class FlatState(gym.ObservationWrapper):
    """A :class:`~drivelab.rl.envs.DrivingEnv` whose observation is :func:`flat_state`'s."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        spaces = env.observation_space
        width = int(np.prod(spaces["neighbours"].shape)) + spaces["goal"].shape[0]
        width += spaces["ego"].shape[0]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (width,), np.float32)

    def observation(self, observation):
        return flat_state(observation)


def make_flat_env(
    scenarios: Sequence[str],
    action_repeat: int,
    neighbours: int,
    env_overrides: Mapping[str, Any] | None = None,
    monitor: bool = False,
) -> gym.Env:
    """The flattened DrivingEnv (in SB3's ``Monitor`` for a SubprocVecEnv worker)."""
    from drivelab.rl.envs import DrivingEnv

    env: gym.Env = FlatState(
        DrivingEnv(scenarios, action_repeat, neighbours, env_overrides=env_overrides)
    )
    if monitor:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env)
    return env


def stock_env_id(scenarios: Sequence[str]) -> str | None:
    """The stock highway-env id the env's scenario wraps (its env class's ``STOCK_ENV_ID``),
    when the env is that one scenario; else None (SB3 trains on the DrivingEnv)."""
    if len(scenarios) != 1:
        return None
    module, _, cls = SCENARIOS[scenarios[0]].entry_point.partition(":")
    return getattr(getattr(importlib.import_module(module), cls), "STOCK_ENV_ID", None)


def stock_config(action_repeat: int) -> dict[str, Any]:
    """What the stock env's own config changes for the bench: drivelab's ContinuousAction
    (``BASE_CONFIG["action"]``: +-5 m/s^2, +-pi/4, clipped) and rates (``SIM_HZ`` simulation,
    a decision every ``action_repeat`` steps: highway-env holds an action for
    ``simulation_frequency // policy_frequency`` frames). Observation and reward stay the
    stock env's."""
    if SIM_HZ % int(action_repeat):
        raise SystemExit(f"action_repeat={action_repeat} must divide drivelab's {SIM_HZ} Hz")
    return {
        "action": dict(BASE_CONFIG["action"]),
        "simulation_frequency": SIM_HZ,
        "policy_frequency": SIM_HZ // int(action_repeat),
    }


def make_stock_env(env_id: str, action_repeat: int, monitor: bool = False) -> gym.Env:
    """The stock highway-env env ``env_id`` with :func:`stock_config` (in SB3's ``Monitor``
    for a SubprocVecEnv worker)."""
    env: gym.Env = gym.make(env_id, config=stock_config(action_repeat))
    if monitor:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env)
    return env


# ---------------------------------------------------------------------- SB3 in the evaluator
_SB3_MODELS: dict[str, Any] = {}


class SB3Agent(StatePolicyAgent):
    """An SB3 policy in drivelab's evaluator, driven as :class:`drivelab.eval.agent.PolicyAgent`
    drives an RL checkpoint (:class:`drivelab.eval.agent.StatePolicyAgent`: the StateBuilder state,
    the action every ``action_repeat`` control steps, held in between), here flattened
    (:func:`flat_state`) into SB3's deterministic ``predict`` (tanh of the Gaussian's mean)."""

    def __init__(self, model: Any, action_repeat: int, neighbours: int, torch_threads: int = 1):
        super().__init__(action_repeat, neighbours, torch_threads)
        self.model = model

    def decide(self, state: dict[str, np.ndarray]) -> np.ndarray:
        action, _ = self.model.predict(flat_state(state), deterministic=True)
        return np.asarray(action, np.float32).reshape(2)


def sb3_agent(settings: Mapping[str, Any]) -> SB3Agent:
    """The evaluator's ``factory`` agent (``settings["agent_factory"] = "bench.sac:sb3_agent"``):
    the SB3 zip at ``settings["sb3_model"]``, loaded once per worker process."""
    from stable_baselines3 import SAC

    path = str(settings["sb3_model"])
    if path not in _SB3_MODELS:
        _SB3_MODELS[path] = SAC.load(path, device="cpu")
    return SB3Agent(_SB3_MODELS[path], settings["action_repeat"], settings["neighbours"])


class StockSB3Agent:
    """An SB3 policy trained on a stock highway-env env, driving the scenario that wraps it:
    every ``action_repeat`` control steps it reads the stock env's observation of the
    scenario's simulator (highway-env's ``observation_factory`` with the stock env's
    ``config["observation"]``, bound to the scenario env: the same road and vehicles, so the
    same array the stock env returns) into SB3's deterministic ``predict``; the action is
    held in between, as highway-env holds it for ``simulation_frequency // policy_frequency``
    frames. The evaluator's agent interface as :class:`drivelab.eval.agent.StatePolicyAgent`'s."""

    kind = "model"
    needs_observation = False

    def __init__(self, model: Any, action_repeat: int, observation_config: Mapping[str, Any]):
        self.model, self.repeat = model, int(action_repeat)
        self.observation_config = dict(observation_config)
        self.spec, self.extras, self.waypoints = None, {}, None
        self.observation: Any = None
        self.t, self.action = 0, np.zeros(2, np.float32)

    def reset(self, env: Any) -> None:
        from highway_env.envs.common.observation import observation_factory

        self.observation = observation_factory(env.unwrapped, self.observation_config)
        self.t, self.action = 0, np.zeros(2, np.float32)

    def act(self, env: Any, record: Mapping[str, np.ndarray]) -> np.ndarray:
        if self.t % self.repeat == 0:
            action, _ = self.model.predict(self.observation.observe(), deterministic=True)
            self.action = np.asarray(action, np.float32).reshape(2)
        self.t += 1
        return self.action.copy()  # the env keeps it in its info: a fresh array per step


_STOCK_OBSERVATIONS: dict[str, dict[str, Any]] = {}


def sb3_stock_agent(settings: Mapping[str, Any]) -> StockSB3Agent:
    """The evaluator's ``factory`` agent for SB3 trained on ``settings["stock_env_id"]``
    (``"bench.sac:sb3_stock_agent"``): the zip at ``settings["sb3_model"]`` and that env's
    observation config, each read once per worker process."""
    from stable_baselines3 import SAC

    path, env_id = str(settings["sb3_model"]), str(settings["stock_env_id"])
    repeat = int(settings["action_repeat"])
    if path not in _SB3_MODELS:
        _SB3_MODELS[path] = SAC.load(path, device="cpu")
    if env_id not in _STOCK_OBSERVATIONS:
        env = make_stock_env(env_id, repeat)
        _STOCK_OBSERVATIONS[env_id] = dict(env.unwrapped.config["observation"])
        env.close()
    return StockSB3Agent(_SB3_MODELS[path], repeat, _STOCK_OBSERVATIONS[env_id])


# ---------------------------------------------------------------------- training
def step_clock(path: str):
    """A Lightning callback for drivelab's run (``+callbacks.bench_clock._target_``):
    ``(perf_counter, env_steps)`` at the start of the step loop and after every vector step,
    written to ``path`` as JSON at the end of training. Built here so that importing this
    module (the evaluator's workers do) does not import Lightning."""
    from lightning.pytorch.callbacks import Callback

    class StepClock(Callback):
        def __init__(self):
            self.ticks: list[tuple[float, int]] = []

        def on_train_batch_start(self, trainer, module, batch, batch_idx) -> None:
            if not self.ticks:
                self.ticks.append((time.perf_counter(), int(module.env_steps)))

        def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx) -> None:
            self.ticks.append((time.perf_counter(), int(module.env_steps)))

        def on_train_end(self, trainer, module) -> None:
            Path(path).write_text(json.dumps(self.ticks))

    return StepClock()


def _sb3_clock():
    from stable_baselines3.common.callbacks import BaseCallback

    class SB3Clock(BaseCallback):
        """``(perf_counter, num_timesteps)`` at the start of ``learn`` and after every step."""

        def __init__(self):
            super().__init__()
            self.ticks: list[tuple[float, int]] = []

        def _on_training_start(self) -> None:
            self.ticks.append((time.perf_counter(), int(self.num_timesteps)))

        def _on_step(self) -> bool:
            self.ticks.append((time.perf_counter(), int(self.num_timesteps)))
            return True

    return SB3Clock()


Pauses = Sequence[tuple[float, float]]


def active(t0: float, t1: float, pauses: Pauses = ()) -> float:
    """Seconds from ``t0`` to ``t1`` outside the ``(start, end)`` pauses."""
    paused = sum(max(0.0, min(t1, end) - max(t0, start)) for start, end in pauses)
    return (t1 - t0) - paused


def rates(
    ticks: Sequence[Sequence[float]], learning_starts: int, pauses: Pauses = ()
) -> dict[str, float]:
    """Env steps per active second (``pauses`` removed) over the step loop (first tick to
    last: ``env_steps_per_s``) and over the learning phase (from the first tick at or past
    ``learning_starts`` to the last: ``learning_steps_per_s``)."""
    (t0, s0), (t1, s1) = ticks[0], ticks[-1]
    tl, sl = next(((t, s) for t, s in ticks if s >= learning_starts), ticks[-1])
    out = {"env_steps_per_s": (s1 - s0) / max(active(t0, t1, pauses), 1e-9)}
    out["learning_steps_per_s"] = (
        (s1 - sl) / active(tl, t1, pauses) if s1 > sl and t1 > tl else float("nan")
    )
    return out


def drivelab_overrides(
    env: dict[str, Any], steps: int, seed: int, h: Mapping[str, Any] = HYPER
) -> list[str]:
    """Hydra overrides of ``python -m drivelab.rl`` for ``h`` (:data:`HYPER`) and the env."""
    scen = ",".join(env["scenarios"])
    return [
        f"env={env['name']}",
        f"env.scenarios=[{scen}]",
        f"env.action_repeat={env['action_repeat']}",
        f"env.neighbours={env['neighbours']}",
        f"seed={seed}",
        f"torch_threads={h['torch_threads']}",
        f"rl.env_steps={steps}",
        f"rl.learning_starts={h['learning_starts']}",
        f"rl.buffer_size={h['buffer_size']}",
        f"rl.updates_per_step={h['updates_per_transition']}",
        f"model.planner.hidden=[{','.join(str(w) for w in h['hidden'])}]",
        f"model.planner.gamma={h['gamma']}",
        f"model.planner.tau={h['tau']}",
        f"model.planner.batch_size={h['batch_size']}",
        f"model.planner.actor_lr={h['lr']}",
        f"model.planner.critic_lr={h['lr']}",
        f"model.planner.alpha_lr={h['lr']}",
        f"model.planner.init_log_alpha={h['init_log_alpha']}",
        f"model.planner.target_entropy={h['target_entropy']}",
    ]


class DrivelabRun:
    """``python -m drivelab.rl`` (training only) in ``run_dir``, in a process group of its
    own that :meth:`run_for` lets run for a slice of time and then stops (SIGSTOP: it and its
    env workers use no CPU while another side runs)."""

    def __init__(
        self, env: dict[str, Any], steps: int, seed: int, run_dir: Path, h: Mapping[str, Any]
    ):
        self.seed, self.run_dir, self.h = seed, run_dir, h
        self.clock = run_dir / "clock.json"
        self.cmd = [
            sys.executable,
            "-m",
            "drivelab.rl",
            *drivelab_overrides(env, steps, seed, h),
            "evaluate=false",
            "resume=false",
            "logger=csv",
            f"hydra.run.dir={run_dir}",
            "+callbacks.bench_clock._target_=bench.sac.step_clock",
            f"+callbacks.bench_clock.path={self.clock}",
        ]
        self.proc: subprocess.Popen | None = None
        self.done = False

    def run_for(self, seconds: float) -> None:
        import signal

        if self.proc is None:
            path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
            self.proc = subprocess.Popen(
                self.cmd, cwd=REPO, env={**os.environ, "PYTHONPATH": path}, start_new_session=True
            )
        else:
            os.killpg(self.proc.pid, signal.SIGCONT)
        try:
            code = self.proc.wait(timeout=seconds)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGSTOP)
            return
        self.done = True
        if code != 0:
            raise RuntimeError(
                f"drivelab's training exited {code} (its log: {self.run_dir}/cli.log): "
                + " ".join(self.cmd)
            )

    def kill(self) -> None:
        """Ends the run's process group (an interrupted bench)."""
        import signal

        if self.proc is not None and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGCONT)
            os.killpg(self.proc.pid, signal.SIGTERM)
            self.proc.wait(timeout=30)

    def result(self, pauses: Pauses) -> dict[str, Any]:
        metrics = json.loads((self.run_dir / "metrics.json").read_text())
        return {
            "seed": self.seed,
            "env_steps": int(metrics["env_steps"]),
            "updates": int(metrics["updates"]),
            "episodes": int(metrics["episodes"]),
            **rates(json.loads(self.clock.read_text()), self.h["learning_starts"], pauses),
            "ckpt": str(self.run_dir / "checkpoints" / "last.ckpt"),
            "command": "python -m drivelab.rl " + " ".join(self.cmd[3:]),
        }


def sb3_sac(venv: Any, seed: int, n_envs: int = 1, h: Mapping[str, Any] = HYPER) -> Any:
    """SB3's SAC with ``h`` on ``venv`` (``n_envs`` gradient steps per vector step: one
    update per transition)."""
    from stable_baselines3 import SAC

    return SAC(
        "MlpPolicy",
        venv,
        learning_rate=h["lr"],
        buffer_size=h["buffer_size"],
        learning_starts=h["learning_starts"],
        batch_size=h["batch_size"],
        tau=h["tau"],
        gamma=h["gamma"],
        train_freq=1,
        gradient_steps=h["updates_per_transition"] * n_envs,
        ent_coef=f"auto_{math.exp(h['init_log_alpha'])}",
        target_entropy=h["target_entropy"],
        policy_kwargs={"net_arch": list(h["hidden"])},
        seed=seed,
        device="cpu",
    )


class SB3Run:
    """SB3's SAC (:data:`HYPER`) on ``n_envs`` flattened DrivingEnvs, or stock envs where
    ``env["sb3_env"]`` names one (:func:`make_stock_env`) (1: DummyVecEnv, as SB3
    wraps a plain env; more: SubprocVecEnv with ``n_envs`` gradient steps per vector step),
    trained in chunks of steps that take about one slice each (``learn`` continued with
    ``reset_num_timesteps=False``: the same run as one ``learn`` call)."""

    def __init__(
        self,
        env: dict[str, Any],
        steps: int,
        seed: int,
        run_dir: Path,
        h: Mapping[str, Any],
        n_envs: int = 1,
    ):
        self.env, self.steps, self.seed, self.run_dir = env, steps, seed, run_dir
        self.h, self.n_envs = h, n_envs
        self.model: Any = None
        self.clock: Any = None
        self.rate = 0.0
        self.done = False

    def run_for(self, seconds: float) -> None:
        import torch
        from stable_baselines3.common.vec_env import SubprocVecEnv

        torch.set_num_threads(self.h["torch_threads"])
        if self.model is None:
            stock = self.env.get("sb3_env")
            if stock:  # the stock highway-env env the scenario wraps (module docstring)
                make: Any = partial(make_stock_env, stock, int(self.env["action_repeat"]))
            else:
                make = partial(
                    make_flat_env,
                    scenarios=list(self.env["scenarios"]),
                    action_repeat=int(self.env["action_repeat"]),
                    neighbours=int(self.env["neighbours"]),
                    env_overrides=self.env.get("env_overrides") or {},
                )
            if self.n_envs == 1:
                venv: Any = make()
            else:
                venv = SubprocVecEnv(
                    [partial(make, monitor=True) for _ in range(self.n_envs)],
                    start_method="fork",
                )
            self.model = sb3_sac(venv, self.seed, self.n_envs, self.h)
            self.clock = _sb3_clock()
        # steps for about `seconds` at the last chunk's rate (100 to start)
        chunk = max(100, int(self.rate * seconds)) if self.rate else 100
        chunk = min(chunk, self.steps - self.model.num_timesteps)
        t0, s0 = time.perf_counter(), self.model.num_timesteps
        self.model.learn(chunk, callback=self.clock, reset_num_timesteps=False)
        self.rate = (self.model.num_timesteps - s0) / (time.perf_counter() - t0)
        if self.model.num_timesteps >= self.steps:
            self.model.save(self.run_dir / "sb3_sac.zip")
            self.model.get_env().close()
            self.done = True

    def kill(self) -> None:
        if self.model is not None and not self.done:
            self.model.get_env().close()

    def result(self, pauses: Pauses) -> dict[str, Any]:
        m = self.model
        return {
            "seed": self.seed,
            "n_envs": self.n_envs,
            "env_steps": int(m.num_timesteps),
            "updates": int(m._n_updates),
            "episodes": int(m._episode_num),
            **rates(self.clock.ticks, self.h["learning_starts"], pauses),
            "sb3_model": str(self.run_dir / "sb3_sac.zip"),
        }


def train_round_robin(
    sides: Sequence[str],
    env: dict[str, Any],
    steps: int,
    seed: int,
    root: Path,
    h: Mapping[str, Any],
    slice_s: float,
) -> dict[str, dict[str, Any]]:
    """Every side trained, taking turns of ``slice_s`` seconds (the others paused), so all
    see the same machine load; each side's speed leaves out the time it was paused."""
    runs: dict[str, Any] = {}
    for side in sides:
        run_dir = root / f"{side}-seed{seed}"
        run_dir.mkdir(parents=True, exist_ok=True)
        if side == "drivelab":
            runs[side] = DrivelabRun(env, steps, seed, run_dir, h)
        else:
            n = 2 if side == "sb3_subproc2" else 1
            runs[side] = SB3Run(env, steps, seed, run_dir, h, n_envs=n)
    pauses: dict[str, list[tuple[float, float]]] = {s: [] for s in sides}
    turns = dict.fromkeys(sides, 0)
    try:
        while not all(r.done for r in runs.values()):
            for side, run in runs.items():
                if run.done:
                    continue
                print(f"\n== {side}, seed {seed}: turn {turns[side] + 1}", flush=True)
                t0 = time.perf_counter()
                run.run_for(slice_s)
                t1 = time.perf_counter()
                turns[side] += 1
                for other in sides:
                    if other != side:
                        pauses[other].append((t0, t1))
    finally:
        for run in runs.values():
            run.kill()
    return {side: {**run.result(pauses[side]), "turns": turns[side]} for side, run in runs.items()}


# ---------------------------------------------------------------------- evaluation
def evaluate_side(
    side: str,
    run: dict[str, Any],
    cfg: Any,
    env: dict[str, Any],
    episodes: int,
    first_seed: int,
    workers: int,
    out_dir: Path,
) -> dict[str, Any]:
    """One trained policy through drivelab's evaluator, with the settings
    :func:`drivelab.commands.rl.eval_settings` gives drivelab's run config ``cfg`` (both sides:
    same controller, lockstep batches and env overrides); the report's overall rates and the
    per-episode records (:func:`drivelab.commands.report.episode_records` + reward)."""
    from drivelab.commands import evaluate as ev
    from drivelab.commands.report import episode_records
    from drivelab.commands.rl import eval_settings

    if side == "drivelab":
        settings, kind = eval_settings(cfg, run["ckpt"]), "checkpoint"
    else:
        settings = {
            **eval_settings(cfg, ""),
            "ckpt": None,
            "agent_factory": "bench.sac:sb3_agent",
            "sb3_model": run["sb3_model"],
            "action_repeat": int(env["action_repeat"]),
            "neighbours": int(env["neighbours"]),
        }
        if env.get("sb3_env"):  # trained on the stock env: reads its observation
            settings.update(agent_factory="bench.sac:sb3_stock_agent", stock_env_id=env["sb3_env"])
        kind = "factory"
    report = ev.evaluate(
        kind,
        settings,
        list(env["scenarios"]),
        episodes,
        first_seed,
        workers,
        out_dir,
        gifs_per_scenario=0,
        label=f"{side} SAC (seed {run['seed']})",
    )
    records = episode_records(report["episodes"])
    for rec, summary in zip(records, report["episodes"], strict=True):
        rec["reward"] = round(float(summary["reward"]), 4)
    o = report["overall"]
    keys = ("success_rate", "crash_rate", "overtime_rate", "driving_score", "avg_reward")
    return {
        **{k: o[k] for k in keys},
        "episodes": records,
        "wall_s": report["wall_time_s"],
    }


def paired(a: Sequence[Mapping[str, Any]], b: Sequence[Mapping[str, Any]], key: str) -> list[float]:
    """Per-episode ``a[key] - b[key]`` over the same (scenario, seed) episodes; raises if the
    two sides were not evaluated on the same episodes."""
    ia = {(e["scenario"], e["seed"]): float(e[key]) for e in a}
    ib = {(e["scenario"], e["seed"]): float(e[key]) for e in b}
    if set(ia) != set(ib) or len(ia) != len(a) or len(ib) != len(b):
        raise ValueError(
            f"the two sides were evaluated on different episodes: "
            f"{sorted(set(ia) ^ set(ib))[:5]} differ"
        )
    return [ia[k] - ib[k] for k in sorted(ia)]


def compare(
    runs_a: Sequence[Mapping[str, Any]], runs_b: Sequence[Mapping[str, Any]]
) -> dict[str, Any]:
    """Paired differences a - b (crash, success, driving score) with their bootstrap CIs;
    runs are paired by training seed, episodes by scenario and seed."""
    from drivelab.stats import paired_bootstrap

    by_seed = {r["seed"]: r for r in runs_b}
    out: dict[str, Any] = {}
    for key in ("crashed", "success", "driving_score"):
        diffs = {
            r["seed"]: paired(r["eval"]["episodes"], by_seed[r["seed"]]["eval"]["episodes"], key)
            for r in runs_a
        }
        out[key] = paired_bootstrap(diffs, resamples=10_000, rng_seed=0)
    crash = [
        (float(x["crashed"]), float(y["crashed"]))
        for r in runs_a
        for x, y in zip(
            sorted(r["eval"]["episodes"], key=lambda e: (e["scenario"], e["seed"])),
            sorted(
                by_seed[r["seed"]]["eval"]["episodes"], key=lambda e: (e["scenario"], e["seed"])
            ),
            strict=True,
        )
    ]
    out["crash_table"] = {
        "both": sum(1 for x, y in crash if x and y),
        "only_a": sum(1 for x, y in crash if x and not y),
        "only_b": sum(1 for x, y in crash if y and not x),
        "neither": sum(1 for x, y in crash if not x and not y),
    }
    return out


# ---------------------------------------------------------------------- the bench
SPEEDS = ("env_steps_per_s", "learning_steps_per_s")
RATES = ("success_rate", "crash_rate", "overtime_rate", "driving_score", "avg_reward")


def summarise(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Medians over the training seeds of the speeds and the evaluation's rates."""
    out = {k: statistics.median(r[k] for r in runs) for k in SPEEDS}
    out.update(
        {k: statistics.median(r["eval"][k] for r in runs) for k in RATES if runs[0].get("eval")}
    )
    out["updates"] = statistics.median(r["updates"] for r in runs)
    return out


def env_folders() -> list[Path]:
    """The ``env`` config group's folders: conf/env, then each plugin config folder's
    (the ``drivelab.conf`` entry points, as ``python -m drivelab.rl`` searches them)."""
    from drivelab.config import plugin_searchpath

    roots = [REPO / "conf", *(Path(p.removeprefix("file://")) for p in plugin_searchpath())]
    return [root / "env" for root in roots if (root / "env").is_dir()]


def env_config(name: str, scenarios: Sequence[str] | None, sb3_env: str = "auto") -> dict[str, Any]:
    """``env/<name>.yaml`` of :func:`env_folders` (``scenarios`` replaces its list), with
    ``sb3_env``: the stock env SB3 trains on (``auto``: the one the env's scenario wraps, if
    any, :func:`stock_env_id`; ``stock``: that one, an error if none; ``drivelab``: None,
    the DrivingEnv)."""
    from omegaconf import OmegaConf

    folders = env_folders()
    path = next((f / f"{name}.yaml" for f in folders if (f / f"{name}.yaml").is_file()), None)
    if path is None:
        known = sorted({p.stem for f in folders for p in f.glob("*.yaml")})
        raise SystemExit(
            f"--env {name}: no env/{name}.yaml in conf/ or a plugin's config folder; "
            f"choose one of {known}"
        )
    env = OmegaConf.to_container(OmegaConf.load(path), resolve=True)
    env.pop("defaults", None)
    if scenarios:
        env["scenarios"] = list(scenarios)
    env["name"] = name
    stock = None if sb3_env == "drivelab" else stock_env_id(env["scenarios"])
    if sb3_env == "stock" and stock is None:
        raise SystemExit(
            f"--sb3-env stock: env {name}'s scenarios {env['scenarios']} wrap no stock "
            f"highway-env env (one scenario whose class declares STOCK_ENV_ID)"
        )
    env["sb3_env"] = stock
    return env


def machine() -> dict[str, Any]:
    import stable_baselines3
    import torch

    from drivelab.runs import git_revision

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "gymnasium": gym.__version__,
        "git_rev": git_revision(),
        "load_average_start": list(os.getloadavg()),
    }


def _finite(x: Any) -> Any:
    """JSON-ready: NaN (an interval over one training seed) becomes None."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return None if isinstance(x, float) and math.isnan(x) else x


def _relative(x: Any, root: Path) -> Any:
    """Paths under the run root written relative to it (the JSON names no temp dir)."""
    if isinstance(x, dict):
        return {k: _relative(v, root) for k, v in x.items()}
    if isinstance(x, list):
        return [_relative(v, root) for v in x]
    if isinstance(x, str) and str(root) in x:
        return x.replace(f"{root}/", "").replace(str(root), ".")
    return x


def print_table(res: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    cfg = res["config"]
    table = Table(
        title=f"SAC, {cfg['steps']} env steps on {cfg['env']['name']} "
        f"({len(cfg['env']['scenarios'])} scenarios"
        f"{'; SB3 on stock ' + cfg['env']['sb3_env'] if cfg['env'].get('sb3_env') else ''}), "
        f"seeds {cfg['seeds']}, "
        f"eval {cfg['episodes_per_scenario']}/scenario "
        f"(medians over seeds)"
    )
    cols = (
        "env steps/s",
        "learning phase",
        "updates",
        "success",
        "crash",
        "overtime",
        "DS",
        "reward",
    )
    table.add_column("side")
    for c in cols:
        table.add_column(c, justify="right")
    for side, s in res["sides"].items():
        speeds = [f"{s[k]:.1f}" for k in SPEEDS] + [f"{s['updates']:.0f}"]
        if "crash_rate" in s:
            evals = [f"{s[k]:.1%}" for k in ("success_rate", "crash_rate", "overtime_rate")]
            evals += [f"{s[k]:.1f}" for k in ("driving_score", "avg_reward")]
        else:
            evals = ["-"] * 5
        table.add_row(side, *speeds, *evals)
    console = Console(width=160)
    console.print(table)
    for name, r in res["ratios"].items():
        console.print(
            f"{name}: env steps/s {r['env_steps_per_s']:.2f}x, learning phase "
            f"{r['learning_steps_per_s']:.2f}x (goal >= 1.0)"
        )
    for name, p in res.get("paired", {}).items():
        c, t = p["crashed"], p["crash_table"]
        a, b = name.split("-", 1)
        console.print(
            f"{name} crash (paired, {c['n_pairs']} episodes): {c['mean']:+.3f} "
            f"[{c['ci_low']:+.3f}, {c['ci_high']:+.3f}] 95% CI; episodes crashed by both / "
            f"only {a} / only {b}: {t['both']} / {t['only_a']} / {t['only_b']}"
        )


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(
        prog="python -m bench.sac",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--steps", type=int, default=20_000, help="env transitions per run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--env", default="straight", help="conf/env/<name>.yaml")
    parser.add_argument("--scenarios", nargs="+", help="replace the env config's scenario list")
    parser.add_argument(
        "--sb3-env",
        choices=("auto", "stock", "drivelab"),
        default="auto",
        help="SB3 on the stock highway-env env the scenario wraps (auto: where it wraps one)",
    )
    parser.add_argument(
        "--sides",
        nargs="+",
        choices=SIDES,
        default=["drivelab", "sb3"],
        help="sb3_subproc2: +25%% time",
    )
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes per scenario")
    parser.add_argument("--first-seed", type=int, default=100_000, help="first evaluation seed")
    parser.add_argument("--workers", type=int, default=2, help="evaluation processes")
    parser.add_argument(
        "--slice", type=float, default=30.0, help="seconds per turn of the round-robin training"
    )
    parser.add_argument("--learning-starts", type=int, default=HYPER["learning_starts"])
    parser.add_argument("--no-eval", action="store_true", help="speed only")
    parser.add_argument("--quick", action="store_true", help="400 steps, 1 episode (a smoke run)")
    parser.add_argument("--out", type=Path, default=Path("bench/sac.json"))
    parser.add_argument("--run-dir", type=Path, help="keep the runs here (default: a temp dir)")
    args = parser.parse_args(argv)
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        raise SystemExit('bench.sac needs stable-baselines3: pip install -e ".[bench]"') from None
    steps, episodes, workers = args.steps, args.episodes, args.workers
    hyper = {**HYPER, "learning_starts": int(args.learning_starts)}
    if args.quick:
        # past one batch (256): drivelab's first update waits for a full batch, SB3's not
        steps, episodes, workers = 400, 1, 1
        hyper["learning_starts"] = min(hyper["learning_starts"], 300)
    if "drivelab" not in args.sides or len(args.sides) < 2:
        raise SystemExit("--sides: drivelab and at least one SB3 side")
    env = env_config(args.env, args.scenarios, args.sb3_env)
    root = args.run_dir or Path(tempfile.mkdtemp(prefix="drivelab-bench-sac-"))
    given = list(sys.argv[1:] if argv is None else argv)
    if "--run-dir" in given:  # where the runs went is not part of the setting
        i = given.index("--run-dir")
        del given[i : i + 2]
    argv_text = " ".join(given)
    res: dict[str, Any] = {
        "command": f"python -m bench.sac {argv_text}".strip(),
        "config": {
            "steps": steps,
            "seeds": list(args.seeds),
            "env": env,
            "hyper": hyper,
            "sb3_ent_coef": f"auto_{math.exp(hyper['init_log_alpha'])}",
            "sides": list(args.sides),
            "episodes_per_scenario": episodes,
            "first_seed": args.first_seed,
            "eval_workers": workers,
        },
        "machine": machine(),
    }
    runs: dict[str, list[dict[str, Any]]] = {s: [] for s in args.sides}
    for seed in args.seeds:
        trained = train_round_robin(args.sides, env, steps, seed, root, hyper, args.slice)
        for side, run in trained.items():
            runs[side].append(run)
    if not args.no_eval:
        from omegaconf import OmegaConf

        for side, side_runs in runs.items():
            for run in side_runs:
                out_dir = root / f"{side}-seed{run['seed']}" / "eval"
                cfg = OmegaConf.load(
                    root / f"drivelab-seed{run['seed']}" / ".hydra" / "config.yaml"
                )
                run["eval"] = evaluate_side(
                    side, run, cfg, env, episodes, args.first_seed, workers, out_dir
                )
    res["runs"] = runs
    res["sides"] = {side: summarise(r) for side, r in runs.items()}
    d = res["sides"]["drivelab"]
    res["ratios"] = {
        f"drivelab/{side}": {k: d[k] / res["sides"][side][k] for k in SPEEDS}
        for side in args.sides
        if side != "drivelab"
    }
    if not args.no_eval:
        res["paired"] = {
            f"drivelab-{side}": compare(runs["drivelab"], runs[side])
            for side in args.sides
            if side != "drivelab"
        }
    res["goal"] = {"env_steps_per_s_ratio": 1.0, "crash_rate": "no worse than SB3's"}
    print_table(res)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    res["machine"]["load_average_end"] = list(os.getloadavg())
    args.out.write_text(json.dumps(_finite(_relative(res, root)), indent=2) + "\n")
    print(f"\nwritten to {args.out} (runs in {root})")
    return res


if __name__ == "__main__":
    main()
