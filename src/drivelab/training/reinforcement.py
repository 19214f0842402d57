"""Reinforcement LightningModule: act in the suite's vector envs, replay, update
(docs/rl.md).

One ``training_step`` is one step of ``rl.num_envs`` environments: the policy acts (uniform
random actions for the first ``rl.learning_starts`` env steps), and while the worker
processes simulate that step the planner runs ``rl.updates_per_step x num_envs`` gradient
updates from the replay (transitions up to the previous step: off-policy, so the same
update-to-data ratio as an interleaved loop, with the simulator and the optimiser on two
cores at once). The encoder -> temporal -> planner chain and every plugin come from the same
groups and YAML as imitation; the planner must act (``produces = "actions"``,
:class:`drivelab.contracts.ActingPlanner`) and owns its optimisers (manual optimisation).
A trajectory predictor (``rl.predictor``: a ``drivelab.predictors`` checkpoint, frozen)
turns the state's ``tracks`` into ``predictions``, once per env step, so the replay stores
them and updates never re-run it. Checkpoints carry the model, the env steps, the RNG
states, and the replay (``checkpoints/replay.pt`` beside ``last.ckpt``), so a killed run
resumes where its last epoch ended.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from collections import deque
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import Tensor, nn

from drivelab.compiling import compile_components
from drivelab.compose import build_component
from drivelab.errors import CompositionError, DivergenceError
from drivelab.rl.envs import make_vector_env
from drivelab.rl.observation import StateBuilder
from drivelab.schema import EGO_DIM, GOAL_DIM, TRACK_FEATURES, TRACK_OUT
from drivelab.training.rng import collect_rng_states, set_rng_states

log = logging.getLogger("drivelab.rl")
#: where the environments' states, actions and rewards and the replay live (host memory); the
#: policy runs on the module's device, and its inputs and updates' batches move there
HOST = torch.device("cpu")


def to_device(value: Any, device: torch.device) -> Any:
    """``value``'s tensors (nested in dicts) on ``device``."""
    if isinstance(value, dict):
        return {k: to_device(v, device) for k, v in value.items()}
    return value.to(device, non_blocking=True) if torch.is_tensor(value) else value


def state_shapes(
    neighbours: int, predictor: bool, state: dict[str, Any] | None = None
) -> dict[str, tuple[int, ...]]:
    """The environment's state fields and shapes (:attr:`StateBuilder.shapes`, with the
    ``rl.state`` options: e.g. the BEV history), plus the predictor's ``predictions`` (the
    shape of ``tracks``, over TRACK_OUT steps) with one."""
    shapes = dict(StateBuilder.from_config(state or None, neighbours=neighbours).shapes)
    if predictor:
        shapes["predictions"] = (neighbours + 1, TRACK_OUT, len(TRACK_FEATURES))
    return shapes


def policy_problems(
    encoder: nn.Module, temporal: nn.Module, planner: nn.Module, shapes: dict[str, tuple]
) -> list[str]:
    """What is wrong with an encoder -> temporal -> planner chain for the RL state: a planner
    that does not act, fields the encoder reads that the environment lacks, widths."""
    problems = []
    name = getattr(planner, "plugin_name", type(planner).__name__)
    if getattr(planner, "produces", "waypoints") != "actions":
        problems.append(
            f"planner '{name}' produces {planner.produces}: it is an imitation planner, "
            f"trained by `python -m drivelab.train`, not by the RL module. Pick an acting "
            f"planner (model=sac, or model/planner=sac)"
        )
    enc = getattr(encoder, "plugin_name", type(encoder).__name__)
    missing = [f for f in getattr(encoder, "reads", ()) if f not in shapes]
    if missing:
        hint = ""
        if "predictions" in missing:
            hint = (
                " (predictions come from a trajectory predictor: set rl.predictor.ckpt=PATH, "
                "from `make stf-predictor`)"
            )
        elif {"bev", "ego_history"} & set(missing):
            hint = (
                " (the BEV masks and the ego history come with rl.state.bev: use "
                "env=think2drive, or set +rl.state.bev={size: 32, history: 4, previous: 4})"
            )
        problems.append(
            f"encoder '{enc}' reads {missing}, which the RL environment does not provide: it "
            f"provides {list(shapes)}{hint}"
        )
    links = [
        ("encoder out_dim", encoder.out_dim, "temporal in_dim", temporal.in_dim),
        ("temporal out_dim", temporal.out_dim, "planner in_dim", planner.in_dim),
        ("state goal", GOAL_DIM, "planner goal_dim", planner.goal_dim),
        ("state ego", EGO_DIM, "planner ego_dim", planner.ego_dim),
    ]
    problems += [f"{a}={x} but {b}={y}" for a, x, b, y in links if int(x) != int(y)]
    if int(getattr(planner, "action_dim", 2)) != 2:
        problems.append(f"planner '{name}' action_dim={planner.action_dim}; the suite acts in 2")
    return problems


class ReinforcementModule(L.LightningModule):
    """Off-policy RL in the suite: env interaction, replay, the planner's own updates."""

    acts = True  # drivelab.eval.rollout drives it with drivelab.eval.agent.PolicyAgent

    def __init__(
        self,
        model: dict[str, Any],
        rl: dict[str, Any],
        predictor: dict[str, Any] | None = None,
    ):
        super().__init__()
        self.save_hyperparameters()
        self.automatic_optimization = False
        self.rl = dict(rl)
        self.neighbours = int(self.rl.get("neighbours", 8))
        self.state_options = dict(self.rl.get("state") or {})
        self.shapes = state_shapes(self.neighbours, predictor is not None, self.state_options)
        self.encoder = build_component("encoder", model["encoder"])
        self.temporal = build_component("temporal", model["temporal"])
        self.planner = build_component("planner", model["planner"])
        if hasattr(self.planner, "bind_encoder"):  # e.g. a world model's decoder heads
            self.planner.bind_encoder(self.encoder)
        self.sequences = getattr(self.planner, "replay", "transitions") == "sequences"
        problems = policy_problems(self.encoder, self.temporal, self.planner, self.shapes)
        if problems:
            raise CompositionError("The RL policy does not fit: " + "; ".join(problems) + ".")
        #: the frozen trajectory predictor (its weights ride in this module's checkpoint)
        self.predictor = None
        if predictor is not None:
            self.predictor = build_component("predictor", dict(predictor)).requires_grad_(False)
        compile_components((self.encoder, self.temporal, self.planner), model.get("compile"))
        self.env_steps = 0  # transitions collected (checkpointed)
        self.episodes = 0
        self.run_dir: Path | None = None
        self.envs: Any = None
        self.buffer: Any = None
        self._obs: dict[str, Tensor] | None = None
        self._recent: deque[dict[str, float]] = deque(maxlen=int(self.rl.get("window", 20)))
        self._returns: np.ndarray | None = None
        self._lengths: np.ndarray | None = None
        self._pending_buffer: dict[str, Any] | None = None
        self._clock: tuple[float, int, int] | None = None
        self._credit = 0.0  # fractional gradient updates carried to the next step
        self.grad_updates = 0
        self._seconds_before = 0.0  # training seconds of the run's earlier (killed) parts
        self._pstate: dict[str, Tensor] | None = None  # a recurrent planner's per-env state
        self._first: Tensor | None = None
        self.dry_run()

    # ------------------------------------------------------------------ the policy
    def features(self, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor, Tensor]:
        """(context ``[B,N,d]``, goal, ego) of a batch of states (moved to the module's
        device)."""
        obs = to_device(obs, self.device)
        tokens = self.encoder(**{f: obs[f] for f in self.encoder.reads})
        empty = tokens.new_zeros(tokens.shape[0], 0, *tokens.shape[1:])
        mask = torch.zeros(tokens.shape[0], 0, dtype=torch.bool, device=tokens.device)
        context = self.temporal(tokens, empty, mask).context
        return context, obs["goal"], obs["ego"]

    def act(self, obs: dict[str, Tensor], deterministic: bool = True) -> Tensor:
        return self.planner.act(*self.features(obs), deterministic=deterministic)

    def dry_run(self) -> None:
        """One action on a zero state of the environment's shapes: contradictions fail here."""
        obs = {
            k: torch.zeros(2, *s, dtype=torch.uint8 if k == "bev" else torch.float32, device=HOST)
            for k, s in self.shapes.items()
        }
        try:
            with torch.no_grad():
                a = self.act(self.add_predictions(obs))
        except Exception as exc:  # noqa: BLE001 - any shape contradiction, named
            shapes = ", ".join(f"{k} {list(v.shape)}" for k, v in obs.items())
            raise CompositionError(
                f"The RL policy fails on a zero state ({shapes}): {type(exc).__name__}: {exc}"
            ) from exc
        if tuple(a.shape) != (2, 2):
            raise CompositionError(f"The planner returned actions {list(a.shape)}; want [B, 2].")

    def add_predictions(self, obs: dict[str, Tensor]) -> dict[str, Tensor]:
        """``predictions`` from the frozen predictor (ego = node 0, absent rows zeroed), run
        on the module's device and stored beside the other fields (on their device)."""
        if self.predictor is None:
            return obs
        neighbours = obs["neighbours"].to(self.device)
        present = torch.cat(
            [torch.ones_like(neighbours[:, :1, 0]), neighbours[:, :, 0]], dim=1
        ).bool()
        with torch.no_grad():
            future = self.predictor(obs["tracks"].to(self.device), present)
        obs = dict(obs)
        obs["predictions"] = (future * present[:, :, None, None]).to(obs["tracks"].device)
        return obs

    # ------------------------------------------------------------------ data flow
    @functools.cached_property
    def stored_fields(self) -> list[str]:
        """What the replay keeps per state: the encoder's fields, the goal and the ego."""
        return sorted({*self.encoder.reads, "goal", "ego"})

    @staticmethod
    def _tensors(obs: dict[str, np.ndarray]) -> dict[str, Tensor]:
        """float32 state fields; uint8 ones (the BEV masks) stay uint8 (4x less replay); on
        the host, as the replay keeps them."""
        out = {}
        for k, v in obs.items():
            v = np.asarray(v)
            dtype = torch.uint8 if v.dtype == np.uint8 else torch.float32
            out[k] = torch.as_tensor(v, dtype=dtype, device=HOST)
        return out

    def train_dataloader(self):
        steps = int(self.rl["steps_per_epoch"])
        return torch.utils.data.DataLoader(range(steps), batch_size=None)

    def on_train_start(self) -> None:
        """The replay (refilled from ``replay.pt`` on resume: Lightning restores the checkpoint
        after ``setup``, so not earlier) and the envs."""
        # local (import cost): torchrl + tensordict take seconds, and drivelab.training.checkpoint
        # imports this module, so every evaluation worker loading a checkpoint would pay for them
        from drivelab.rl.buffer import ReplayBuffer, SequenceReplay

        n = int(self.rl["num_envs"])
        if self.buffer is None and self.sequences:
            self.buffer = SequenceReplay(
                int(self.rl["buffer_size"]),
                int(self.planner.batch_size),
                int(self.planner.sequence_length),
                n,
                priority=float(self.rl.get("replay_priority", 0.0)),
            )
        elif self.buffer is None:
            self.buffer = ReplayBuffer(int(self.rl["buffer_size"]), int(self.planner.batch_size))
        if self._pending_buffer is not None:
            self.buffer.load_state_dict(self._pending_buffer)
            self._pending_buffer = None

        self.envs = make_vector_env(
            self.rl["scenarios"],
            num_envs=int(self.rl["num_envs"]),
            action_repeat=int(self.rl["action_repeat"]),
            neighbours=self.neighbours,
            env_overrides=self.rl.get("env_overrides") or {},
            asynchronous=bool(self.rl.get("asynchronous", True)),
            state=self.state_options or None,
            reward=dict(self.rl.get("reward") or {}) or None,
            scenario_sampling=self.rl.get("scenario_sampling") or "uniform",
        )
        # a resumed run starts fresh episodes, from seeds no earlier episode used
        obs, _ = self.envs.reset(seed=int(self.rl["seed"]) * 100_003 + self.env_steps)
        self._obs = self.add_predictions(self._tensors(obs))
        self._returns, self._lengths = np.zeros(n), np.zeros(n, dtype=np.int64)
        self._clock = (time.perf_counter(), self.env_steps, self.grad_updates)
        if self.sequences:  # every env's stream starts an episode
            self._first = torch.ones(n, dtype=torch.bool, device=self.device)
            self._pstate = self.planner.initial_state(n)
            self._add_rows(
                torch.arange(n, device=HOST),
                self._obs,
                torch.zeros(n, 2, device=HOST),
                torch.zeros(n, device=HOST),
                torch.zeros(n, dtype=torch.bool, device=HOST),
                torch.ones(n, dtype=torch.bool, device=HOST),
            )

    def on_train_end(self) -> None:
        if self.envs is not None:
            self.envs.close()
            self.envs = None

    def close_envs(self) -> None:
        """Stop the env workers after an error in a step (or SIGTERM): called by the RL
        command's ``finally``, since without it the run waited on them forever instead of
        exiting with the error (Lightning calls no module hook on an exception)."""
        if self.envs is not None:
            envs, self.envs = self.envs, None
            try:
                envs.close(terminate=True) if hasattr(envs, "step_async") else envs.close()
            except Exception:  # noqa: BLE001 - the step's own error is the one to report
                log.warning("closing the env workers after an error failed", exc_info=True)

    def training_step(self, batch: Any, batch_idx: int) -> None:
        n = int(self.rl["num_envs"])
        obs = self._obs
        assert obs is not None
        if self.env_steps < int(self.rl["learning_starts"]):
            actions = self.planner.random_actions(n)
            # the policy's state starts afresh
            self._first = torch.ones(n, dtype=torch.bool, device=self.device)
        elif self.sequences:
            assert self._pstate is not None and self._first is not None
            with torch.no_grad():
                actions, self._pstate = self.planner.act_step(
                    *self.features(obs), self._pstate, self._first, deterministic=False
                )
            self._first = torch.zeros(n, dtype=torch.bool, device=self.device)
        else:
            with torch.no_grad():
                actions = self.act(obs, deterministic=False)
        # float32 on the host for the envs and the replay, whatever the model's device and
        # precision (bf16-mixed's autocast hands back bfloat16 actions)
        actions = actions.detach().to(HOST, torch.float32)
        asynchronous = hasattr(self.envs, "step_async")
        if asynchronous:
            self.envs.step_async(actions.numpy())
        logs = self._updates(n)
        if asynchronous:
            next_obs, reward, terminated, truncated, info = self.envs.step_wait()
        else:
            next_obs, reward, terminated, truncated, info = self.envs.step(actions.numpy())
        done = np.logical_or(terminated, truncated)
        ended = np.flatnonzero(done)
        next_t = self._tensors(next_obs)
        real_next = next_t
        if len(ended):  # the ended episodes' own last states (SAME_STEP reset them already)
            real_next = {k: v.clone() for k, v in next_t.items()}
            for i in ended:
                for k, v in info["final_obs"][i].items():
                    real_next[k][i] = torch.as_tensor(
                        np.asarray(v), dtype=torch.float32, device=HOST
                    )
        real_t = self.add_predictions(real_next)
        keep = self.stored_fields
        if self.sequences:
            self._sequence_rows(real_t, next_t, actions, reward, terminated, ended)
        else:
            self.buffer.add(
                {k: obs[k] for k in keep},
                actions,
                torch.as_tensor(reward, dtype=torch.float32, device=HOST),
                {k: real_t[k] for k in keep},
                torch.as_tensor(terminated, device=HOST),
            )
        self._obs = real_t
        if len(ended) and self.predictor is not None:  # forecasts for the reset rows only
            rows = torch.from_numpy(ended)
            fresh = self.add_predictions({k: v[rows] for k, v in next_t.items()})
            self._obs = {k: v.clone() for k, v in real_t.items()}
            for k, v in fresh.items():
                self._obs[k][rows] = v
        elif len(ended):
            self._obs = next_t
        self.env_steps += n
        self._episodes(reward, done, info)
        self._log(logs)

    def _add_rows(self, env, obs, action, reward, terminal, first) -> None:
        keep = self.stored_fields
        self.buffer.add(env, {k: obs[k] for k in keep}, action, reward, terminal, first)

    def _sequence_rows(self, real_t, next_t, actions, reward, terminated, ended) -> None:
        """Every env's step (its real last state where an episode ended), then a first row
        for each env that started a new episode (SAME_STEP autoreset)."""
        n = actions.shape[0]
        self._add_rows(
            torch.arange(n, device=HOST),
            real_t,
            actions,
            torch.as_tensor(reward, dtype=torch.float32, device=HOST),
            torch.as_tensor(terminated, device=HOST),
            torch.zeros(n, dtype=torch.bool, device=HOST),
        )
        if len(ended):
            rows = torch.from_numpy(ended)
            k = len(ended)
            self._add_rows(
                rows,
                {f: v[rows] for f, v in next_t.items()},
                torch.zeros(k, 2, device=HOST),
                torch.zeros(k, device=HOST),
                torch.zeros(k, dtype=torch.bool, device=HOST),
                torch.ones(k, dtype=torch.bool, device=HOST),
            )
            assert self._first is not None
            self._first[rows.to(self._first.device)] = True

    def _ready(self) -> bool:
        if self.sequences:
            return self.buffer.ready()
        return len(self.buffer) >= int(self.planner.batch_size)

    def _updates(self, n: int) -> dict[str, Tensor]:
        if self.env_steps < int(self.rl["learning_starts"]) or not self._ready():
            return {}
        # rl.updates_per_step gradient updates per transition; a fraction (a world model's
        # replay ratio, e.g. 1/16) carries over until it makes a whole update
        self._credit += float(self.rl["updates_per_step"]) * n
        count = int(self._credit)
        self._credit -= count
        if not count:
            return {}
        optimizers = dict(zip(self._optimizer_names, self._as_list(self.optimizers()), strict=True))
        logs: dict[str, Tensor] = {}
        for _ in range(count):
            self.grad_updates += 1
            batch = to_device(self.buffer.sample(), self.device)
            logs = self.planner.update(batch, self.features, optimizers, self.manual_backward)
            bad = [k for k, v in logs.items() if not bool(torch.isfinite(v))]
            if bad:
                raise DivergenceError(
                    f"RL training diverged after {self.env_steps} env steps: "
                    f"{', '.join(f'{k} = {float(logs[k])}' for k in bad)} is not finite. Lower "
                    f"the planner's learning rates (model.planner.critic_lr/actor_lr) or the "
                    f"reward scale; checkpoints/last.ckpt holds the last finished epoch."
                )
        return logs

    @staticmethod
    def _as_list(opts: Any) -> list[Any]:
        return list(opts) if isinstance(opts, (list, tuple)) else [opts]

    def _episodes(self, reward: np.ndarray, done: np.ndarray, info: dict[str, Any]) -> None:
        assert self._returns is not None and self._lengths is not None
        self._returns += reward
        self._lengths += 1
        final = info.get("final_info", {})
        for i in np.flatnonzero(done):
            self._recent.append(
                {
                    "return": float(self._returns[i]),
                    "length": float(self._lengths[i]),
                    "success": float(bool(final.get("success", np.zeros(len(done)))[i])),
                    "crash": float(
                        bool(final.get("crashed", np.zeros(len(done)))[i])
                        or bool(final.get("hit_static", np.zeros(len(done)))[i])
                    ),
                }
            )
            self._returns[i], self._lengths[i] = 0.0, 0
            self.episodes += 1

    def train_seconds(self) -> float:
        """Training wall time so far, over every resumed part of the run."""
        since = 0.0 if self._clock is None else time.perf_counter() - self._clock[0]
        return self._seconds_before + since

    def out_of_time(self) -> bool:
        budget = self.rl.get("time_budget_s")
        return budget is not None and self.train_seconds() >= float(budget)

    def _log(self, logs: dict[str, Tensor]) -> None:
        """Progress and losses every ``trainer.log_every_n_steps`` steps only: each
        ``self.log`` costs Lightning ~0.5 ms of Python, and a dozen per step were ~30 % of a
        SAC step on this machine (cProfile); the budget check runs every step."""
        if self.env_steps >= int(self.rl["env_steps"]) or self.out_of_time():
            self.trainer.should_stop = True
        connector = getattr(self._trainer, "_logger_connector", None)
        if connector is not None and not connector.should_update_logs:
            return
        t0, s0, g0 = self._clock or (time.perf_counter(), self.env_steps, self.grad_updates)
        elapsed = time.perf_counter() - t0
        rate = (self.env_steps - s0) / elapsed if elapsed > 0 else 0.0
        grad_rate = (self.grad_updates - g0) / elapsed if elapsed > 0 else 0.0
        self.log("rl/env_steps", float(self.env_steps), prog_bar=True, on_step=True)
        self.log("rl/env_steps_per_s", rate, prog_bar=True, on_step=True)
        self.log("rl/grad_steps_per_s", grad_rate, prog_bar=True, on_step=True)
        if self._recent:
            for key in ("return", "success", "crash", "length"):
                value = float(np.mean([e[key] for e in self._recent]))
                self.log(f"rl/episode_{key}", value, prog_bar=key == "return", on_step=True)
        for k, v in logs.items():
            bar = k == "imagined_return"  # a world model's dreamt return, in the bar
            self.log(f"train/{k}", v, on_step=True, on_epoch=False, prog_bar=bar)

    # ------------------------------------------------------------------ optimisers
    def configure_optimizers(self):
        groups = self.planner.optimizer_groups()
        feature = self.planner.feature_group
        if feature not in groups:
            raise CompositionError(
                f"planner '{self.planner.plugin_name}' names feature_group={feature!r}, not "
                f"one of its optimisers {list(groups)}."
            )
        shared = [p for m in (self.encoder, self.temporal) for p in m.parameters()]
        self._optimizer_names = list(groups)
        opts = []
        for name, group in groups.items():
            params, lr = group[0], group[1]
            extra = dict(group[2]) if len(group) > 2 else {}  # e.g. Adam's eps
            params = list(params) + (shared if name == feature else [])
            # fused Adam: one kernel over the group's tensors (the per-tensor loop costs more
            # than the arithmetic for SAC's small networks on a CPU)
            fused = all(p.device.type in ("cpu", "cuda") for p in params) or None
            opts.append(torch.optim.Adam(params, lr=float(lr), fused=fused, **extra))
        return opts

    # ------------------------------------------------------------------ checkpoints
    def replay_path(self) -> Path | None:
        return None if self.run_dir is None else self.run_dir / "checkpoints" / "replay.pt"

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        checkpoint["env_steps"] = int(self.env_steps)
        checkpoint["grad_updates"] = int(self.grad_updates)
        checkpoint["train_seconds"] = float(self.train_seconds())
        checkpoint["episodes"] = int(self.episodes)
        checkpoint["rng_states"] = [collect_rng_states()]
        path = self.replay_path()
        if path is not None and self.buffer is not None and bool(self.rl.get("save_replay", True)):
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            torch.save(self.buffer.state_dict(), tmp)
            tmp.replace(path)  # atomic: a kill mid-write leaves the previous replay

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.env_steps = int(checkpoint.get("env_steps", 0))
        self.grad_updates = int(checkpoint.get("grad_updates", 0))
        self._seconds_before = float(checkpoint.get("train_seconds", 0.0))
        self.episodes = int(checkpoint.get("episodes", 0))
        states = checkpoint.get("rng_states") or []
        if states:
            set_rng_states(states[0])
        path = self.replay_path()
        if path is not None and path.is_file():
            try:
                self._pending_buffer = torch.load(path, weights_only=True)
            except Exception as exc:  # noqa: BLE001 - a corrupt replay loses only the replay
                log.warning("replay %s unreadable (%s): the replay starts empty", path, exc)
        elif path is not None:
            log.warning("no %s: the resumed run's replay starts empty", path)


def epochs_for(env_steps: int, steps_per_epoch: int, num_envs: int) -> int:
    """Epochs of ``steps_per_epoch`` vector steps that collect ``env_steps`` transitions."""
    return max(1, math.ceil(int(env_steps) / (int(steps_per_epoch) * int(num_envs))))
