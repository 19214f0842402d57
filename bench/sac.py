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
subprocess; ``logger=csv``), with its default 2 asynchronous env workers (``drivelab``: the
envs step while the updates run, drivelab.training.reinforcement) and with one env in its own
process (``drivelab_1env``: ``rl.num_envs=1 rl.asynchronous=false``). SB3 runs its default
single env (``sb3``: DummyVecEnv, as SB3 wraps a plain env) and SubprocVecEnv with 2 workers
and 2 gradient steps per vector step (``sb3_subproc2``: still one update per transition).
The like-for-like pairs (:data:`PAIRS`) are ``drivelab`` / ``sb3_subproc2`` (2 cores) and
``drivelab_1env`` / ``sb3`` (1 core); each ratio comes with Student-t intervals over the runs
and over the rounds of turns (:func:`like_for_like`). Before training, :func:`update_cost`
times one update of each side and one env transition, the costs that bound those ratios, and
:func:`parameter_counts` checks that the networks are the same size.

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

from bench import MATMUL_PRECISION
from drivelab.eval.agent import StatePolicyAgent
from drivelab.schema import SIM_HZ
from drivelab.sim.base import BASE_CONFIG
from drivelab.sim.suite import SCENARIOS

REPO = Path(__file__).resolve().parent.parent
#: drivelab's sides -> their overrides of ``python -m drivelab.rl`` beyond the bench's:
#: 2 asynchronous env workers (its default), and 1 env stepped in its own process
DRIVELAB_SIDES: dict[str, tuple[str, ...]] = {
    "drivelab": (),
    "drivelab_1env": ("rl.num_envs=1", "rl.asynchronous=false"),
}
#: SB3's sides -> envs (1: DummyVecEnv, SB3's default; 2: SubprocVecEnv, 2 gradient steps
#: per vector step)
SB3_SIDES: dict[str, int] = {"sb3": 1, "sb3_subproc2": 2}
SIDES = (*DRIVELAB_SIDES, *SB3_SIDES)
#: the like-for-like pairs (drivelab side, SB3 side): the same cores, one update per transition
PAIRS: dict[str, tuple[str, str]] = {
    "2 cores": ("drivelab", "sb3_subproc2"),
    "1 core": ("drivelab_1env", "sb3"),
}
#: the issue's goal for each like-for-like ratio of env steps/s in the learning phase
GOAL_RATIO = 1.25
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
    module (the evaluator's workers do) does not import Lightning. Building it pins the
    run's float32 matmul precision to :data:`bench.MATMUL_PRECISION`, as SB3's side is."""
    import torch
    from lightning.pytorch.callbacks import Callback

    torch.set_float32_matmul_precision(MATMUL_PRECISION)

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


def turn_rates(
    ticks: Sequence[Sequence[float]], turns: Pauses, learning_starts: int
) -> list[float]:
    """Env steps per second inside each ``(start, end)`` turn, over its learning-phase ticks
    (first to last tick of the turn at or past ``learning_starts``); NaN for a turn with
    fewer than two (the random phase, a turn that only started the process)."""
    out = []
    for t0, t1 in turns:
        inside = [(t, s) for t, s in ticks if t0 <= t <= t1 and s >= learning_starts]
        if len(inside) < 2 or inside[-1][0] <= inside[0][0]:
            out.append(float("nan"))
        else:
            out.append((inside[-1][1] - inside[0][1]) / (inside[-1][0] - inside[0][0]))
    return out


def drivelab_module(env: Mapping[str, Any], h: Mapping[str, Any] = HYPER) -> Any:
    """The ReinforcementModule ``python -m drivelab.rl`` builds with the bench's overrides
    (untrained), for the parameter counts and the update costs."""
    from drivelab.commands.rl import build_module
    from drivelab.config import compose

    return build_module(compose(drivelab_overrides(env, 400, 0, h), config_name="rl"))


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


class Side:
    """One side's training run (``side``: a key of :data:`DRIVELAB_SIDES` or
    :data:`SB3_SIDES`), ``steps`` env transitions of seed ``seed`` in ``run_dir``, trained in
    turns by :meth:`run_for` until ``done``; :meth:`ticks` is its step clock."""

    def __init__(
        self, side: str, env: dict[str, Any], steps: int, seed: int, run_dir: Path, h: Mapping
    ):
        self.side, self.env, self.steps = side, env, steps
        self.seed, self.run_dir, self.h = seed, run_dir, h
        self.done = False

    def ticks(self) -> list[tuple[float, int]]:
        raise NotImplementedError

    def summary(self) -> dict[str, Any]:
        """The side's own fields of :meth:`result` (its counts and where its model is)."""
        raise NotImplementedError

    def result(self, pauses: Pauses, turns: Pauses) -> dict[str, Any]:
        """The run's counts and speeds: over the loop and the learning phase with ``pauses``
        (the other sides' turns) left out (:func:`rates`), and per turn (:func:`turn_rates`)."""
        ticks, starts = self.ticks(), self.h["learning_starts"]
        return {
            "seed": self.seed,
            **self.summary(),
            **rates(ticks, starts, pauses),
            "turns": len(turns),
            "turn_s": [round(t1 - t0, 2) for t0, t1 in turns],
            "turn_steps_per_s": turn_rates(ticks, turns, starts),
        }


class DrivelabRun(Side):
    """``python -m drivelab.rl`` (training only, with the side's overrides) in ``run_dir``, in
    a process group of its own that :meth:`run_for` lets run for a slice of time and then
    stops (SIGSTOP: it and its env workers use no CPU while another side runs)."""

    def __init__(self, *args: Any):
        super().__init__(*args)
        run_dir, h = self.run_dir, self.h
        self.clock = run_dir / "clock.json"
        self.cmd = [
            sys.executable,
            "-m",
            "drivelab.rl",
            *drivelab_overrides(self.env, self.steps, self.seed, h),
            *DRIVELAB_SIDES[self.side],
            "evaluate=false",
            "resume=false",
            "logger=csv",
            f"hydra.run.dir={run_dir}",
            "+callbacks.bench_clock._target_=bench.sac.step_clock",
            f"+callbacks.bench_clock.path={self.clock}",
        ]
        self.proc: subprocess.Popen | None = None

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

    def ticks(self) -> list[tuple[float, int]]:
        return [tuple(t) for t in json.loads(self.clock.read_text())]

    def summary(self) -> dict[str, Any]:
        metrics = json.loads((self.run_dir / "metrics.json").read_text())
        return {
            "env_steps": int(metrics["env_steps"]),
            "updates": int(metrics["updates"]),
            "episodes": int(metrics["episodes"]),
            "ckpt": str(self.run_dir / "checkpoints" / "last.ckpt"),
            "command": "python -m drivelab.rl " + " ".join(self.cmd[3:]),
        }


def sb3_kwargs(seed: int, n_envs: int = 1, h: Mapping[str, Any] = HYPER) -> dict[str, Any]:
    """SB3's ``SAC(...)`` arguments for ``h`` (``n_envs`` gradient steps per vector step:
    one update per transition): the recipe the bench's JSON stores."""
    return {
        "policy": "MlpPolicy",
        "learning_rate": h["lr"],
        "buffer_size": h["buffer_size"],
        "learning_starts": h["learning_starts"],
        "batch_size": h["batch_size"],
        "tau": h["tau"],
        "gamma": h["gamma"],
        "train_freq": 1,
        "gradient_steps": h["updates_per_transition"] * n_envs,
        "ent_coef": f"auto_{math.exp(h['init_log_alpha'])}",
        "target_entropy": h["target_entropy"],
        "policy_kwargs": {"net_arch": list(h["hidden"])},
        "seed": seed,
        "device": "cpu",
    }


def sb3_sac(venv: Any, seed: int, n_envs: int = 1, h: Mapping[str, Any] = HYPER) -> Any:
    """SB3's SAC with ``h`` on ``venv`` (:func:`sb3_kwargs`)."""
    from stable_baselines3 import SAC

    kwargs = sb3_kwargs(seed, n_envs, h)
    return SAC(kwargs.pop("policy"), venv, **kwargs)


#: the networks' parts, drivelab's SACPlanner attribute -> SB3's SAC attribute
PARTS = {
    "actor": "policy.actor",
    "critics": "policy.critic",
    "target_critics": "policy.critic_target",
    "log_alpha": "log_ent_coef",
}


def parameter_counts(env: Mapping[str, Any], h: Mapping[str, Any] = HYPER) -> dict[str, Any]:
    """Both sides' parameter counts per part (:data:`PARTS`), drivelab's from the module
    ``python -m drivelab.rl`` builds with the bench's overrides, SB3's from its SAC on the
    env it trains on; ``equal``: whether every part matches (it cannot where SB3 reads a
    stock env's own observation, whose width is not drivelab's state's)."""
    import operator

    import torch

    def count(x: Any) -> int:
        if isinstance(x, torch.Tensor):
            return int(x.numel())
        return sum(int(q.numel()) for q in x.parameters())

    planner = drivelab_module(env, h).planner
    stock = env.get("sb3_env")
    venv = (
        make_stock_env(stock, int(env["action_repeat"]))
        if stock
        else make_flat_env(env["scenarios"], int(env["action_repeat"]), int(env["neighbours"]))
    )
    model = sb3_sac(venv, seed=0, h=h)
    ours = {k: count(getattr(planner, k)) for k in PARTS}
    theirs = {k: count(operator.attrgetter(a)(model)) for k, a in PARTS.items()}
    venv.close()
    return {"drivelab": ours, "sb3": theirs, "equal": ours == theirs}


class SB3Run(Side):
    """SB3's SAC (:data:`HYPER`) on the side's ``n_envs`` (:data:`SB3_SIDES`) flattened
    DrivingEnvs, or stock envs where ``env["sb3_env"]`` names one (:func:`make_stock_env`)
    (1: DummyVecEnv, as SB3 wraps a plain env; more: SubprocVecEnv with ``n_envs`` gradient
    steps per vector step), trained in chunks of steps that take about one slice each
    (``learn`` continued with ``reset_num_timesteps=False``: the same run as one ``learn``
    call)."""

    def __init__(self, *args: Any):
        super().__init__(*args)
        self.n_envs = SB3_SIDES[self.side]
        self.model: Any = None
        self.clock: Any = None
        self.rate = 0.0

    def run_for(self, seconds: float) -> None:
        import torch
        from stable_baselines3.common.vec_env import SubprocVecEnv

        torch.set_num_threads(self.h["torch_threads"])
        if self.model is None:
            torch.set_float32_matmul_precision(MATMUL_PRECISION)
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
        # steps for about `seconds` at the last chunk's rate (100 to start); a chunk stops at
        # learning_starts, and the first one after it is 100 steps again: the random phase's
        # rate says nothing of the learning phase's (sized from it, a turn ran 4x too long)
        done = self.model.num_timesteps
        chunk = max(100, int(self.rate * seconds)) if self.rate else 100
        starts = int(self.h["learning_starts"])
        if done < starts:
            chunk = min(chunk, starts - done)
        chunk = min(chunk, self.steps - done)
        t0 = time.perf_counter()
        self.model.learn(chunk, callback=self.clock, reset_num_timesteps=False)
        new = self.model.num_timesteps
        self.rate = 0.0 if done < starts <= new else (new - done) / (time.perf_counter() - t0)
        if self.model.num_timesteps >= self.steps:
            self.model.save(self.run_dir / "sb3_sac.zip")
            self.model.get_env().close()
            self.done = True

    def kill(self) -> None:
        if self.model is not None and not self.done:
            self.model.get_env().close()

    def ticks(self) -> list[tuple[float, int]]:
        return list(self.clock.ticks)

    def summary(self) -> dict[str, Any]:
        m = self.model
        return {
            "n_envs": self.n_envs,
            "env_steps": int(m.num_timesteps),
            "updates": int(m._n_updates),
            "episodes": int(m._episode_num),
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
        kind = DrivelabRun if side in DRIVELAB_SIDES else SB3Run
        runs[side] = kind(side, env, steps, seed, run_dir, h)
    pauses: dict[str, list[tuple[float, float]]] = {s: [] for s in sides}
    turns: dict[str, list[tuple[float, float]]] = {s: [] for s in sides}
    try:
        while not all(r.done for r in runs.values()):
            for side, run in runs.items():
                if run.done:
                    continue
                print(f"\n== {side}, seed {seed}: turn {len(turns[side]) + 1}", flush=True)
                t0 = time.perf_counter()
                run.run_for(slice_s)
                t1 = time.perf_counter()
                turns[side].append((t0, t1))
                for other in sides:
                    if other != side:
                        pauses[other].append((t0, t1))
    finally:
        for run in runs.values():
            run.kill()
    return {side: run.result(pauses[side], turns[side]) for side, run in runs.items()}


def like_for_like(runs: Mapping[str, Sequence[Mapping[str, Any]]]) -> dict[str, Any]:
    """Per :data:`PAIRS` pair whose sides both ran: drivelab's learning-phase env steps/s over
    SB3's, per run (training seed) and per round (turn r of each side: adjacent in time, so
    under the same load), each with the Student-t 95% interval of its mean (NaN with one)."""
    from drivelab.stats import mean_ci

    out: dict[str, Any] = {}
    for name, (a, b) in PAIRS.items():
        if a not in runs or b not in runs:
            continue
        theirs = {r["seed"]: r for r in runs[b]}
        per_run, per_round = [], []
        for r in runs[a]:
            other = theirs[r["seed"]]
            per_run.append(r["learning_steps_per_s"] / other["learning_steps_per_s"])
            rounds = zip(r["turn_steps_per_s"], other["turn_steps_per_s"], strict=False)
            per_round += [x / y for x, y in rounds if math.isfinite(x) and math.isfinite(y)]
        by_run, by_round = mean_ci(per_run), mean_ci(per_round)  # (mean, std, low, high)
        out[name] = {
            "sides": [a, b],
            "per_run": per_run,
            "runs_mean": by_run[0],
            "runs_ci": list(by_run[2:]),
            "per_round": per_round,
            "rounds_mean": by_round[0],
            "rounds_ci": list(by_round[2:]),
            "goal": GOAL_RATIO,
        }
    return out


# ---------------------------------------------------------------------- the per-step costs
def update_cost(
    env: Mapping[str, Any],
    h: Mapping[str, Any] = HYPER,
    rounds: int = 5,
    updates: int = 40,
    env_steps: int = 200,
) -> dict[str, Any]:
    """What the speeds are made of, in one process and alternated round by round, so both
    sides share the machine's load: one gradient update of each side (its replay sample of
    ``batch_size`` included: drivelab's ``SACPlanner.update`` on its ``ReplayBuffer``, SB3's
    ``SAC.train(gradient_steps=1)`` on its own), ``updates`` per round and side, and one env
    transition (the DrivingEnv's ``action_repeat`` simulator steps and its state, with a random
    action). Medians per round in ms; ``sb3_over_drivelab``: SB3's update time over drivelab's
    per round, with the Student-t 95% interval over the rounds.

    With an update ``U`` and a transition ``E`` (both sides step the same env), one update
    per transition bounds each like-for-like ratio (:data:`PAIRS`): on 1 core both run
    ``E + U`` per transition, so the ratio is at most ``(E + U_sb3) / (E + U_drivelab)``; on 2
    cores SB3's SubprocVecEnv steps its 2 envs at once and then makes 2 updates
    (``E / 2 + U_sb3`` per transition), drivelab's asynchronous workers step while it
    updates (at best ``max(U_drivelab, E / 2)``)."""
    import numpy as np
    import torch
    from stable_baselines3.common.logger import Logger

    from drivelab.rl.buffer import ReplayBuffer
    from drivelab.stats import mean_ci

    torch.set_num_threads(int(h["torch_threads"]))
    torch.set_float32_matmul_precision(MATMUL_PRECISION)
    torch.manual_seed(0)
    batch, fill = int(h["batch_size"]), 4 * int(h["batch_size"])
    module = drivelab_module(env, h)
    planner = module.planner
    optimizers = dict(zip(planner.optimizer_groups(), module.configure_optimizers(), strict=True))
    replay = ReplayBuffer(int(h["buffer_size"]), batch)

    def states() -> dict[str, torch.Tensor]:
        return {k: torch.randn(fill, *module.shapes[k]) for k in module.stored_fields}

    actions = torch.rand(fill, 2) * 2 - 1
    replay.add(states(), actions, torch.randn(fill), states(), torch.zeros(fill, dtype=torch.bool))

    def ours() -> None:
        planner.update(replay.sample(), module.features, optimizers, lambda loss: loss.backward())

    venv = make_flat_env(env["scenarios"], int(env["action_repeat"]), int(env["neighbours"]))
    model = sb3_sac(venv, seed=0, h=h)
    model.set_logger(Logger(folder=None, output_formats=[]))
    width = venv.observation_space.shape[0]
    rng = np.random.default_rng(0)
    for _ in range(fill):
        model.replay_buffer.add(
            rng.standard_normal((1, width), dtype=np.float32),
            rng.standard_normal((1, width), dtype=np.float32),
            rng.uniform(-1, 1, (1, 2)).astype(np.float32),
            rng.standard_normal(1).astype(np.float32),
            np.zeros(1, dtype=np.float32),
            [{}],
        )

    def theirs() -> None:
        model.train(gradient_steps=1, batch_size=batch)

    def transition() -> None:
        _, _, terminated, truncated, _ = venv.step(venv.action_space.sample())
        if terminated or truncated:
            venv.reset()

    venv.reset(seed=0)
    venv.action_space.seed(0)

    def median_ms(fn: Any, n: int) -> float:
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return 1e3 * statistics.median(times)

    ours(), theirs(), transition()  # warm-up
    per_round: dict[str, list[float]] = {"drivelab": [], "sb3": [], "transition": []}
    for r in range(rounds):
        order = [("drivelab", ours), ("sb3", theirs)]
        for side, fn in order if r % 2 == 0 else order[::-1]:
            per_round[side].append(median_ms(fn, updates))
        per_round["transition"].append(median_ms(transition, env_steps // rounds))
    venv.close()
    ratios = [t / o for o, t in zip(per_round["drivelab"], per_round["sb3"], strict=True)]
    mean, _, low, high = mean_ci(ratios)
    e = statistics.median(per_round["transition"])
    u_ours, u_sb3 = statistics.median(per_round["drivelab"]), statistics.median(per_round["sb3"])
    return {
        "rounds": rounds,
        "updates_per_round": updates,
        "update_ms": {"drivelab": u_ours, "sb3": u_sb3},
        "transition_ms": e,
        "per_round_ms": per_round,
        "sb3_over_drivelab": {"per_round": ratios, "mean": mean, "ci": [low, high]},
        "bounds": {
            "1 core": (e + u_sb3) / (e + u_ours),
            "2 cores": (e / 2 + u_sb3) / max(u_ours, e / 2),
        },
    }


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

    if side in DRIVELAB_SIDES:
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
            f"{r['learning_steps_per_s']:.2f}x"
        )
    for name, r in res["like_for_like"].items():
        a, b = r["sides"]
        console.print(
            f"like for like, {name} ({a}/{b}), learning phase: {r['runs_mean']:.2f}x "
            f"[{r['runs_ci'][0]:.2f}, {r['runs_ci'][1]:.2f}] over {len(r['per_run'])} runs, "
            f"{r['rounds_mean']:.2f}x [{r['rounds_ci'][0]:.2f}, {r['rounds_ci'][1]:.2f}] over "
            f"{len(r['per_round'])} rounds (goal >= {r['goal']})",
            markup=False,  # "[nan, nan]" is not a style tag
        )
    for name, p in res.get("paired", {}).items():
        c, t = p["crashed"], p["crash_table"]
        a, b = name.split("-", 1)
        console.print(
            f"{name} crash (paired, {c['n_pairs']} episodes): {c['mean']:+.3f} "
            f"[{c['ci_low']:+.3f}, {c['ci_high']:+.3f}] 95% CI; episodes crashed by both / "
            f"only {a} / only {b}: {t['both']} / {t['only_a']} / {t['only_b']}",
            markup=False,
        )


def print_costs(c: Mapping[str, Any]) -> None:
    u, r = c["update_ms"], c["sb3_over_drivelab"]
    print(
        f"one update: drivelab {u['drivelab']:.2f} ms, SB3 {u['sb3']:.2f} ms (SB3 / drivelab "
        f"{r['mean']:.2f} [{r['ci'][0]:.2f}, {r['ci'][1]:.2f}] over {c['rounds']} rounds); one "
        f"transition {c['transition_ms']:.2f} ms; so the like-for-like ratios are at most "
        + ", ".join(f"{k} {v:.2f}x" for k, v in c["bounds"].items())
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
        default=list(SIDES),
        help="default: all four, the two like-for-like pairs (PAIRS)",
    )
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes per scenario")
    parser.add_argument("--first-seed", type=int, default=100_000, help="first evaluation seed")
    parser.add_argument("--workers", type=int, default=2, help="evaluation processes")
    parser.add_argument(
        "--slice", type=float, default=30.0, help="seconds per turn of the round-robin training"
    )
    parser.add_argument("--learning-starts", type=int, default=HYPER["learning_starts"])
    parser.add_argument(
        "--threads",
        type=int,
        default=HYPER["torch_threads"],
        help="torch threads of both sides' updates (the same on both: like for like)",
    )
    parser.add_argument(
        "--costs-only",
        action="store_true",
        help="only the per-update and per-transition costs and the ratios they bound",
    )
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
    hyper = {
        **HYPER,
        "learning_starts": int(args.learning_starts),
        "torch_threads": int(args.threads),
    }
    if args.quick:
        # past one batch (256): drivelab's first update waits for a full batch, SB3's not
        steps, episodes, workers = 400, 1, 1
        hyper["learning_starts"] = min(hyper["learning_starts"], 300)
    ours = [s for s in args.sides if s in DRIVELAB_SIDES]
    theirs = [s for s in args.sides if s in SB3_SIDES]
    if not ours or not theirs or len(set(args.sides)) != len(args.sides):
        raise SystemExit(
            f"--sides {' '.join(args.sides)}: name each side once, at least one of drivelab's "
            f"({', '.join(DRIVELAB_SIDES)}) and one of SB3's ({', '.join(SB3_SIDES)})"
        )
    env = env_config(args.env, args.scenarios, args.sb3_env)
    params = parameter_counts(env, hyper)
    if not env.get("sb3_env") and not params["equal"]:
        raise SystemExit(
            f"bench.sac: the two sides' parameter counts differ (drivelab {params['drivelab']}, "
            f"SB3 {params['sb3']}): their speeds would not compare the same networks"
        )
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
            "drivelab_sides": {s: list(DRIVELAB_SIDES[s]) for s in ours},
            "sb3_kwargs": {s: sb3_kwargs(0, SB3_SIDES[s], hyper) for s in theirs},
            "parameters": params,
            "matmul_precision": MATMUL_PRECISION,
            "slice_s": args.slice,
            "episodes_per_scenario": episodes,
            "first_seed": args.first_seed,
            "eval_workers": workers,
        },
        "machine": machine(),
    }
    res["costs"] = (
        update_cost(env, hyper, rounds=2, updates=3, env_steps=10)
        if args.quick
        else update_cost(env, hyper)
    )
    print_costs(res["costs"])
    if args.costs_only:
        return write(res, args.out, root)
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
                    root / f"{ours[0]}-seed{run['seed']}" / ".hydra" / "config.yaml"
                )
                run["eval"] = evaluate_side(
                    side, run, cfg, env, episodes, args.first_seed, workers, out_dir
                )
    res["runs"] = runs
    res["sides"] = {side: summarise(r) for side, r in runs.items()}
    sides = res["sides"]
    res["ratios"] = {
        f"{a}/{b}": {k: sides[a][k] / sides[b][k] for k in SPEEDS} for a in ours for b in theirs
    }
    res["like_for_like"] = like_for_like(runs)
    if not args.no_eval:
        res["paired"] = {f"{a}-{b}": compare(runs[a], runs[b]) for a in ours for b in theirs}
    res["goal"] = {
        "like_for_like_learning_steps_per_s_ratio": GOAL_RATIO,
        "crash_rate": "no worse than SB3's",
    }
    print_table(res)
    return write(res, args.out, root)


def write(res: dict[str, Any], out: Path, root: Path) -> dict[str, Any]:
    """The bench's JSON (NaN as null, the run root's paths relative), with the end's load."""
    out.parent.mkdir(parents=True, exist_ok=True)
    res["machine"]["load_average_end"] = list(os.getloadavg())
    out.write_text(json.dumps(_finite(_relative(res, root)), indent=2) + "\n")
    print(f"\nwritten to {out} (runs in {root})")
    return res


if __name__ == "__main__":
    main()
