"""Suite scenarios as RL environments: a gymnasium env with a Dict state, and its vector env.

:class:`DrivingEnv` drives one scenario of the suite (or samples one per episode from a
list): the state is :class:`drivelab.rl.observation.StateBuilder`'s, an action
``[acc, steer]`` in [-1, 1] is held for ``action_repeat`` 10 Hz control steps (2: a 5 Hz
policy, as the notes' SB3 anchor on highway-fast) and the reward is the scenario's own
(``env.step``'s, summed over the held steps; each scenario documents it beside its code).
An episode ends as the scenario says: terminated on a collision or success, truncated at
its time limit. :func:`make_vector_env` runs several in gymnasium's vector envs (worker
processes for ``num_envs > 1``, ``async``), resetting an ended episode in the same step
(``AutoresetMode.SAME_STEP``: ``info["final_obs"]`` holds its last state for the replay).

Think2Drive's environment (docs/think2drive-env.md): ``state={bev: {...}}`` adds the stacked
BEV history and the ego history (:class:`~drivelab.rl.observation.StateBuilder`),
``reward={kind: think2drive, ...}`` replaces the scenario's reward by Eq. 8
(``drivelab_dreamer.reward.Think2DriveReward``, a ``drivelab.rewards`` plugin; it also ends
an episode on a deviation beyond ``d_max`` or a red light run), and
``scenario_sampling="balanced"`` gives the scenarios a worker fails more episodes
(:class:`ScenarioSampler`).
"""

from __future__ import annotations

import warnings
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from drivelab.rl.observation import EnvConfigError, StateBuilder
from drivelab.rl.rewards import make_reward
from drivelab.runs import to_plain
from drivelab.schema import CONTROL_DT
from drivelab.sim.suite import make_env

#: what each step's ``info`` carries (ScenarioStatus facts the training module logs)
INFO_KEYS = ("success", "crashed", "hit_static", "timed_out", "route_completion")
#: ``scenario_sampling`` kinds
SAMPLING_KINDS = ("uniform", "balanced")


class ScenarioSampler:
    """Which scenario a worker's next episode runs (Think2Drive's scenario-sampling brick).

    ``uniform``: each equally likely (the draw every env made before, bit for bit).
    ``balanced``: scenario k with probability proportional to ``1 - success_k + epsilon``,
    ``success_k`` its success rate over its last ``window`` episodes in this worker (0 before
    its first), so the scenarios the policy fails get more episodes and ``epsilon`` keeps
    the mastered ones in the mix. Each worker keeps its own statistics (no traffic between
    processes; with many workers they see the same trend).

    ``scenario_sampling`` is ``"uniform"``, ``"balanced"`` or ``{kind: balanced, window: 20,
    epsilon: 0.1}``.
    """

    def __init__(self, count: int, kind: str = "uniform", window: int = 20, epsilon: float = 0.1):
        if kind not in SAMPLING_KINDS:
            raise EnvConfigError(
                f"rl.scenario_sampling={kind!r}: choose one of {list(SAMPLING_KINDS)}"
            )
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
            raise EnvConfigError(
                f"rl.scenario_sampling.window={window!r} must be an integer >= 1 (episodes)"
            )
        try:
            eps = float(epsilon)
        except (TypeError, ValueError):
            eps = float("nan")
        if not eps > 0 or not np.isfinite(eps):
            raise EnvConfigError(
                f"rl.scenario_sampling.epsilon={epsilon!r} must be a finite number > 0 (it "
                f"keeps every scenario's probability above zero)"
            )
        self.kind, self.window, self.epsilon = kind, int(window), eps
        self.outcomes = [deque(maxlen=self.window) for _ in range(int(count))]

    @classmethod
    def from_config(cls, count: int, config: str | Mapping[str, Any] | None) -> ScenarioSampler:
        config = to_plain(config)
        if config is None:
            return cls(count)
        if isinstance(config, str):
            return cls(count, config)
        if not isinstance(config, Mapping):
            raise EnvConfigError(
                f"rl.scenario_sampling must be 'uniform', 'balanced' or a mapping {{kind: "
                f"balanced, window: 20, epsilon: 0.1}}, got {config!r}"
            )
        unknown = sorted(set(config) - {"kind", "window", "epsilon"})
        if unknown:
            raise EnvConfigError(
                f"rl.scenario_sampling has unknown keys {unknown}; valid keys: "
                f"['kind', 'window', 'epsilon']"
            )
        return cls(count, **{"kind": "balanced", **config})

    def success_rates(self) -> np.ndarray:
        return np.array([float(np.mean(o)) if o else 0.0 for o in self.outcomes])

    def probabilities(self) -> np.ndarray:
        n = len(self.outcomes)
        if self.kind == "uniform":
            return np.full(n, 1.0 / n)
        weights = 1.0 - self.success_rates() + self.epsilon
        return weights / weights.sum()

    def sample(self, rng: np.random.Generator) -> int:
        if self.kind == "uniform":
            return int(rng.integers(len(self.outcomes)))
        return int(rng.choice(len(self.outcomes), p=self.probabilities()))

    def record(self, index: int, success: bool) -> None:
        """An episode of scenario ``index`` ended (terminated or truncated) with ``success``."""
        self.outcomes[int(index)].append(bool(success))


class DrivingEnv(gym.Env):
    """One or several suite scenarios (one sampled per episode) with the RL state.

    ``state``: ``rl.state`` (None: the kinematic state; ``{bev: {...}}``: plus the BEV and
    ego history, the ``drivelab.states`` piece of drivelab-dreamer), ``reward``: ``rl.reward``
    (:func:`drivelab.rl.rewards.make_reward`), ``scenario_sampling``:
    :class:`ScenarioSampler`'s config.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        scenarios: Sequence[str],
        action_repeat: int = 2,
        neighbours: int = 8,
        env_overrides: Mapping[str, Mapping[str, Any]] | None = None,
        state: Mapping[str, Any] | None = None,
        reward: Mapping[str, Any] | None = None,
        scenario_sampling: str | Mapping[str, Any] = "uniform",
    ):
        # gymnasium's passive checker flags highway-env's reused info dict; drivelab copies
        # what it keeps (_info), so the warning says nothing here
        warnings.filterwarnings("ignore", message=".*infos returned by `step`.*share an object")
        if not scenarios:
            raise ValueError("DrivingEnv needs at least one scenario")
        if int(action_repeat) < 1:
            raise ValueError(f"action_repeat={action_repeat} must be >= 1")
        self.scenarios = list(scenarios)
        self.action_repeat = int(action_repeat)
        # every setting is checked before any simulator is built
        self.state = StateBuilder.from_config(state, neighbours=neighbours, every=action_repeat)
        self.reward_fn = make_reward(reward)
        self.sampler = ScenarioSampler.from_config(len(self.scenarios), scenario_sampling)
        overrides = dict(env_overrides or {})
        self.envs = {
            name: make_env(name, config=overrides.get(name), render=False)
            for name in self.scenarios
        }
        self.observation_space = gym.spaces.Dict(
            {k: _space(shape, self.state.dtypes[k]) for k, shape in self.state.shapes.items()}
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.current = self.scenarios[0]
        self.env = self.envs[self.current]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        name = self.scenarios[self.sampler.sample(self.np_random)]
        self.env, self.current = self.envs[name], name
        # each episode's scenario seed is drawn from this env's seeded RNG: a reset(seed=s)
        # replays the same sequence of episodes
        _, info = self.env.reset(seed=int(self.np_random.integers(2**31 - 1)))
        self.state.reset(self.env)
        if self.reward_fn is not None:
            self.reward_fn.reset(self.env)
        return self.state.observe(self.env), self._info(info, name)

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float32).reshape(2), -1.0, 1.0)
        self.state.record_action(action)
        total, terminated, truncated, info = 0.0, False, False, {}
        for _ in range(self.action_repeat):
            _, reward, terminated, truncated, info = self.env.step(action)
            self.state.tick(self.env)
            total += float(reward)
            if terminated or truncated:
                break
        if self.reward_fn is not None:
            dt = self.action_repeat * CONTROL_DT
            total, ends = self.reward_fn.step(self.env, action, info.get("drivelab", {}), dt)
            terminated = bool(terminated or ends)
        out = self._info(info, self.current)
        if terminated or truncated:
            self.sampler.record(out["scenario"], bool(out["success"]))
        state = self.state.observe(self.env)
        return state, total, terminated, truncated, out

    def _info(self, info: Mapping[str, Any], name: str) -> dict[str, Any]:
        status = info.get("drivelab", {})
        out = {k: status.get(k, False) for k in INFO_KEYS}
        out["route_completion"] = float(status.get("route_completion", 0.0))
        out["scenario"] = self.scenarios.index(name)
        return out

    def close(self):
        for env in self.envs.values():
            env.close()


def _space(shape: tuple[int, ...], dtype: type) -> gym.spaces.Box:
    """A field's space: ``bev`` is uint8 in [0, 255], every other field float32."""
    if dtype == np.uint8:
        return gym.spaces.Box(0, 255, shape, np.uint8)
    return gym.spaces.Box(-np.inf, np.inf, shape, np.float32)


def make_vector_env(
    scenarios: Sequence[str],
    num_envs: int = 1,
    action_repeat: int = 2,
    neighbours: int = 8,
    env_overrides: Mapping[str, Mapping[str, Any]] | None = None,
    asynchronous: bool = True,
    state: Mapping[str, Any] | None = None,
    reward: Mapping[str, Any] | None = None,
    scenario_sampling: str | Mapping[str, Any] = "uniform",
) -> gym.vector.VectorEnv:
    """``num_envs`` :class:`DrivingEnv` copies; in worker processes when ``asynchronous`` and
    ``num_envs > 1`` (2 workers gave 1.82x on 2 cores, the notes), else in this process.
    ``state``, ``reward`` and ``scenario_sampling`` are checked here, before any worker starts.
    """
    state, reward, scenario_sampling = (
        to_plain(state),
        to_plain(reward),
        to_plain(scenario_sampling),
    )
    StateBuilder.from_config(state, neighbours=neighbours, every=action_repeat)
    make_reward(reward)
    ScenarioSampler.from_config(max(len(scenarios), 1), scenario_sampling)
    kwargs = dict(
        scenarios=list(scenarios),
        action_repeat=action_repeat,
        neighbours=neighbours,
        env_overrides={k: dict(v) for k, v in (env_overrides or {}).items()},
        state=state,
        reward=reward,
        scenario_sampling=scenario_sampling,
    )
    fns = [lambda: DrivingEnv(**kwargs) for _ in range(int(num_envs))]
    mode = gym.vector.AutoresetMode.SAME_STEP
    if asynchronous and int(num_envs) > 1:
        return gym.vector.AsyncVectorEnv(fns, autoreset_mode=mode, context="fork")
    return gym.vector.SyncVectorEnv(fns, autoreset_mode=mode)
