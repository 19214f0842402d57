"""The replay buffer: torchrl's ``TensorDictReplayBuffer`` over a ``LazyTensorStorage``.

torchrl (pinned with tensordict, pyproject.toml) stores each transition's fields as one
preallocated tensor per field and wraps at capacity (the oldest transitions are overwritten
first). Sampling draws uniform indices and gathers them from the storage in one call: 0.22 ms
per batch of 256 against 0.47 ms through torchrl's sampler on this machine (docs/rl.md).
:meth:`ReplayBuffer.state_dict` holds the filled part as plain tensors,
so a killed run resumes with its buffer (``weights_only`` loading).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from drivelab.errors import ConfigError

#: where the replay lives: host memory, whatever device the policy runs on (its samples move
#: there, drivelab.training.reinforcement); its indices and draws are made here too
HOST = torch.device("cpu")
#: per-transition fields beside the state fields (``obs/<f>``, ``next/<f>``)
TRANSITION_FIELDS = ("action", "reward", "terminated")


class ReplayBuffer:
    """Uniform replay of ``capacity`` transitions ``(s, a, r, s', terminated)``."""

    def __init__(self, capacity: int, batch_size: int):
        logging.getLogger("torchrl").setLevel(logging.WARNING)
        if int(batch_size) < 1 or int(capacity) < int(batch_size):
            raise ConfigError(
                f"rl.buffer_size={capacity} is smaller than the batch size {batch_size}: the "
                f"buffer must hold at least one batch. Raise rl.buffer_size or lower "
                f"model.planner.batch_size."
            )
        self.capacity, self.batch_size = int(capacity), int(batch_size)
        self._storage = LazyTensorStorage(self.capacity, device=HOST)
        self._rb = TensorDictReplayBuffer(storage=self._storage)
        self.added = 0  # transitions ever added (wrapping keeps the last `capacity`)

    def __len__(self) -> int:
        return len(self._rb)

    def add(
        self,
        obs: Mapping[str, torch.Tensor],
        action: torch.Tensor,
        reward: torch.Tensor,
        next_obs: Mapping[str, torch.Tensor],
        terminated: torch.Tensor,
    ) -> None:
        """A batch of ``n`` transitions (leading dim n on every tensor)."""
        n = int(action.shape[0])
        data = {f"obs/{k}": v for k, v in obs.items()}
        data.update({f"next/{k}": v for k, v in next_obs.items()})
        data.update(
            action=action.float(),
            reward=reward.float().reshape(n),
            terminated=terminated.bool().reshape(n),
        )
        self._rb.extend(TensorDict(data, batch_size=[n]))
        self.added += n

    def sample(self, batch_size: int | None = None) -> dict[str, torch.Tensor]:
        """A uniform batch: ``obs`` and ``next`` state dicts, ``action``, ``reward``,
        ``terminated``."""
        # uniform indices into the filled storage, read in one gather: the same distribution as
        # torchrl's RandomSampler, without its sampler bookkeeping (0.28 against 0.47 ms per
        # batch of 256 here)
        idx = torch.randint(0, len(self._rb), (int(batch_size or self.batch_size),), device=HOST)
        td = self._storage[idx]
        out: dict[str, torch.Tensor | dict[str, torch.Tensor]] = {"obs": {}, "next": {}}
        for key, value in td.items():
            if "/" in key:
                part, field = key.split("/", 1)
                out[part][field] = value  # type: ignore[index]
            elif key in TRANSITION_FIELDS:
                out[key] = value
        return out  # type: ignore[return-value]

    def state_dict(self) -> dict[str, torch.Tensor | int]:
        """The stored transitions, in storage order, plus the write cursor."""
        n = len(self._rb)
        state: dict[str, torch.Tensor | int] = {"added": self.added, "size": n}
        if n:
            td = self._storage[:n]
            state.update({f"data/{k}": v.clone() for k, v in td.items()})
        state["cursor"] = int(self.added % self.capacity)
        return state

    def load_state_dict(self, state: Mapping[str, torch.Tensor | int]) -> None:
        n = int(state.get("size", 0))
        self.added = int(state.get("added", 0))
        if not n:
            return
        data = {k[len("data/") :]: v for k, v in state.items() if k.startswith("data/")}
        self._rb.extend(TensorDict(data, batch_size=[n]))
        # the next write goes where the saved buffer's would have (the oldest transition)
        self._rb._writer._cursor = int(state["cursor"]) % self.capacity


#: per-step fields of a sequence replay beside the state fields (``obs/<f>``)
STEP_FIELDS = ("action", "reward", "terminal", "first")


class SequenceReplay:
    """Replay of B x T step sequences for world models (DreamerV3's replay), one ring per env.

    Each env's steps are stored in order: ``(obs_t, a_{t-1}, r_t, terminal_t, first_t)``, an
    episode start a row with ``first`` and no action. A sequence is T consecutive rows of one
    env; it may cross an episode start (``first`` resets the model's state there, as DreamerV3).
    ``priority`` (0-1, Think2Drive's termination-priority replay brick) is the fraction of each
    batch drawn as sequences that end within their last quarter on a terminal step, so the rare
    crashes are replayed far more often than uniform sampling would; the rest are uniform.

    torchrl's ``SliceSampler`` samples within trajectories only and keeps one storage for all
    envs; this needs per-env order across episode boundaries and the terminal windows, so the
    storage is one preallocated tensor per field (uint8 stays uint8: a BEV step is 12 kB).
    """

    def __init__(
        self,
        capacity: int,
        batch_size: int,
        sequence_length: int,
        num_envs: int,
        priority: float = 0.0,
    ):
        self.envs, self.length = int(num_envs), int(sequence_length)
        self.per_env = int(capacity) // max(1, self.envs)
        if self.per_env < self.length or int(batch_size) < 1:
            raise ConfigError(
                f"rl.buffer_size={capacity} over {num_envs} envs holds {self.per_env} steps "
                f"per env, fewer than one sequence of {sequence_length}: raise rl.buffer_size "
                f"or lower model.planner.sequence_length."
            )
        if not 0.0 <= float(priority) <= 1.0:
            raise ConfigError(f"rl.replay_priority={priority} must lie in [0, 1].")
        self.batch_size, self.priority = int(batch_size), float(priority)
        self.data: dict[str, torch.Tensor] = {}
        self.count = torch.zeros(self.envs, dtype=torch.long, device=HOST)  # rows per env
        self.added = 0

    def __len__(self) -> int:
        return int(torch.clamp(self.count, max=self.per_env).sum())

    def _alloc(self, key: str, value: torch.Tensor) -> None:
        shape = (self.envs, self.per_env, *value.shape[1:])
        self.data[key] = torch.zeros(shape, dtype=value.dtype, device=HOST)

    def add(
        self,
        env: torch.Tensor,
        obs: Mapping[str, torch.Tensor],
        action: torch.Tensor,
        reward: torch.Tensor,
        terminal: torch.Tensor,
        first: torch.Tensor,
    ) -> None:
        """Rows ``[n]`` for the envs ``env [n]`` (an env may appear twice: its ended episode's
        last step, then its next episode's first)."""
        row = {f"obs/{k}": v for k, v in obs.items()}
        n = int(env.shape[0])
        row.update(
            action=action.float().reshape(n, -1),
            reward=reward.float().reshape(n),
            terminal=terminal.bool().reshape(n),
            first=first.bool().reshape(n),
        )
        for k, v in row.items():
            if k not in self.data:
                self._alloc(k, v)
        for i in range(n):
            e = int(env[i])
            slot = int(self.count[e]) % self.per_env
            for k, v in row.items():
                self.data[k][e, slot] = v[i]
            self.count[e] += 1
        self.added += n

    def ready(self) -> bool:
        return bool((self.count >= self.length).any())

    def _windows(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(env ``[n]``, first row (a count) ``[n]``) of uniform windows."""
        stored = torch.clamp(self.count, max=self.per_env)
        starts = torch.clamp(stored - self.length + 1, min=0).double()
        env = torch.multinomial(starts, n, replacement=True)
        offset = (torch.rand(n, device=HOST) * starts[env]).long()
        return env, self.count[env] - stored[env] + offset

    def _terminal_windows(self, n: int) -> tuple[torch.Tensor, torch.Tensor] | None:
        term = self.data["terminal"]
        stored = torch.clamp(self.count, max=self.per_env)
        hits = []
        for e in range(self.envs):
            lo = int(self.count[e] - stored[e])
            rows = torch.arange(lo + self.length - 1, int(self.count[e]), device=HOST)
            if len(rows):
                rows = rows[term[e, rows % self.per_env]]
                hits.append(torch.stack([torch.full_like(rows, e), rows], 1))
        if not hits or not sum(len(h) for h in hits):
            return None
        hit = torch.cat(hits)[torch.randint(0, sum(len(h) for h in hits), (n,), device=HOST)]
        # end in the last quarter
        back = torch.randint(0, max(1, self.length // 4), (n,), device=HOST)
        end = torch.minimum(hit[:, 1] + back, self.count[hit[:, 0]] - 1)
        return hit[:, 0], end - self.length + 1

    def sample(self, batch_size: int | None = None) -> dict[str, torch.Tensor]:
        """``obs`` (fields ``[B, T, ...]``), ``action``, ``reward``, ``terminal``, ``first``."""
        b = int(batch_size or self.batch_size)
        k = int(round(self.priority * b))
        env, start = self._windows(b - k)
        if k:
            pri = self._terminal_windows(k)
            if pri is None:
                pri = self._windows(k)
            env, start = torch.cat([env, pri[0]]), torch.cat([start, pri[1]])
        idx = (start[:, None] + torch.arange(self.length, device=HOST)) % self.per_env
        out: dict[str, torch.Tensor | dict[str, torch.Tensor]] = {"obs": {}}
        for key, value in self.data.items():
            seq = value[env[:, None], idx]
            if key.startswith("obs/"):
                out["obs"][key[4:]] = seq  # type: ignore[index]
            else:
                out[key] = seq
        first = out["first"].clone()  # type: ignore[union-attr]
        first[:, 0] = True  # a window's first row starts the model's state from scratch
        out["first"] = first
        return out  # type: ignore[return-value]

    def state_dict(self) -> dict[str, torch.Tensor | int]:
        """The written slots only (a ring fills from slot 0, so a prefix): a run's replay file
        grows with its data, not with the preallocated capacity."""
        used = int(torch.clamp(self.count, max=self.per_env).max()) if self.envs else 0
        state: dict[str, torch.Tensor | int] = {"added": self.added, "count": self.count.clone()}
        state.update({f"data/{k}": v[:, :used].clone() for k, v in self.data.items()})
        return state

    def load_state_dict(self, state: Mapping[str, torch.Tensor | int]) -> None:
        self.added = int(state.get("added", 0))
        count = state.get("count")
        if isinstance(count, torch.Tensor) and count.shape == self.count.shape:
            self.count = count.clone()
        for k, v in state.items():
            if k.startswith("data/") and isinstance(v, torch.Tensor):
                if v.shape[0] != self.envs or v.shape[1] > self.per_env:
                    raise ValueError(
                        f"replay {k} has shape {list(v.shape)}; this run stores "
                        f"{self.envs} envs x {self.per_env} steps"
                    )
                self._alloc(k[5:], v[:, 0])
                self.data[k[5:]][:, : v.shape[1]] = v
