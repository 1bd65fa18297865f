"""Episode replay: whole episodes stored in fixed-size arrays and sampled as padded batches.

Recurrent Q-learning unrolls the LSTM from a zero state over each sampled episode (R2D2 with whole
episodes, which PBMaze keeps short), so the unit of storage is the episode, not the transition.
Subclasses of the learner register extra per-step fields (MI tables, fictitious observations,
delivery flags, global states) by name; the buffer stores and samples them like the core fields.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch as th

FieldSpec = tuple[tuple[int, ...], np.dtype]


class EpisodeBatch(NamedTuple):
    """A batch of episodes, padded to the longest one (``T`` steps, ``T + 1`` observations)."""

    observations: dict[str, th.Tensor]  # agent -> (B, T + 1, obs_dim)
    actions: th.Tensor  # (B, T, n_agents) long
    rewards: th.Tensor  # (B, T)
    dones: th.Tensor  # (B, T): the step ended the episode (terminated or truncated)
    terminated: th.Tensor  # (B, T): the step ended the episode by termination
    mask: th.Tensor  # (B, T): the step exists
    extras: dict[str, th.Tensor]  # name -> (B, T, *shape)
    lengths: th.Tensor  # (B,)
    indices: np.ndarray | None = None  # (B,): the episodes' slots in the buffer (None: not from one)


def _core_fields(obs_dims: dict[str, int], n_agents: int) -> dict[str, FieldSpec]:
    fields: dict[str, FieldSpec] = {f"obs/{a}": ((d,), np.dtype(np.float32)) for a, d in obs_dims.items()}
    fields.update(
        actions=((n_agents,), np.dtype(np.int64)),
        rewards=((), np.dtype(np.float32)),
        terminated=((), np.dtype(bool)),
    )
    return fields


class EpisodeCollector:
    """Builds the current episode of each of ``n_envs`` environments, one vectorised step at a time."""

    def __init__(self, n_envs: int, max_length: int, fields: dict[str, FieldSpec]):
        self.n_envs, self.max_length, self.fields = n_envs, max_length, fields
        self.data = {
            name: np.zeros((n_envs, max_length + 1, *shape), dtype=dtype)
            for name, (shape, dtype) in fields.items()
        }
        self.t = np.zeros(n_envs, dtype=np.int64)

    def add(self, values: dict[str, np.ndarray]) -> None:
        """Write one step (every env at its own current position)."""
        if (self.t >= self.max_length).any():
            raise RuntimeError(f"an episode ran longer than the maze's episode_limit ({self.max_length})")
        rows = np.arange(self.n_envs)
        for name, value in values.items():
            self.data[name][rows, self.t] = value
        self.t += 1

    def finish(self, env_index: int, final_obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Close env ``env_index``'s episode with its final observation; return it and start anew."""
        length = int(self.t[env_index])
        episode = {name: array[env_index, : length + 1].copy() for name, array in self.data.items()}
        for agent, obs in final_obs.items():
            episode[f"obs/{agent}"][length] = obs
        episode["length"] = np.array(length)
        self.t[env_index] = 0
        for array in self.data.values():
            array[env_index] = 0
        return episode


@dataclass
class _Cache:
    version: np.ndarray  # (capacity,) the version each slot's values were computed at; -1: none
    values: th.Tensor | None = None  # (capacity, max_length, *shape)


class EpisodeReplayBuffer:
    """A ring buffer of whole episodes with registered extra per-step fields.

    It also caches values derived from stored episodes (:meth:`cached`): the learner's target
    network outputs stay valid until the next target copy, and an episode is sampled several
    times between copies, so each is computed once per copy instead of once per sample.

    :param buffer_size: capacity in transitions, as in SB3 (``buffer_size // max_length`` episodes).
    :param max_length: the longest possible episode (the maze's ``episode_limit``).
    :param obs_dims: observation size of each agent.
    :param extra_fields: name -> (per-step shape, dtype) of fields a subclass stores.
    """

    def __init__(
        self,
        buffer_size: int,
        max_length: int,
        obs_dims: dict[str, int],
        extra_fields: dict[str, FieldSpec] | None = None,
        device: th.device | str = "cpu",
    ):
        self.max_length = max_length
        self.capacity = max(1, buffer_size // max_length)
        self.agents = tuple(obs_dims)
        self.extra_names = tuple(extra_fields or {})
        self.fields = {**_core_fields(obs_dims, len(obs_dims)), **(extra_fields or {})}
        self.device = th.device(device)
        self.storage = {
            name: np.zeros((self.capacity, max_length + 1, *shape), dtype=dtype)
            for name, (shape, dtype) in self.fields.items()
        }
        self.lengths = np.zeros(self.capacity, dtype=np.int64)
        self.pos = 0
        self.full = False
        self._caches: dict[str, _Cache] = {}

    def __getstate__(self) -> dict:
        # caches are derived (and tied to one network's weights): never saved with the replay
        return {**self.__dict__, "_caches": {}}

    def new_collector(self, n_envs: int) -> EpisodeCollector:
        return EpisodeCollector(n_envs, self.max_length, self.fields)

    def __len__(self) -> int:
        return self.capacity if self.full else self.pos

    def add(self, episode: dict[str, np.ndarray]) -> None:
        length = int(episode["length"])
        if not 1 <= length <= self.max_length:
            raise ValueError(f"episode length {length} outside [1, {self.max_length}]")
        for name, array in self.storage.items():
            array[self.pos] = 0
            array[self.pos, : length + 1] = episode[name][: length + 1]
        self.lengths[self.pos] = length
        for cache in self._caches.values():
            cache.version[self.pos] = -1
        self.pos = (self.pos + 1) % self.capacity
        self.full = self.full or self.pos == 0

    def sample(self, batch_size: int, rng: np.random.Generator) -> EpisodeBatch:
        if len(self) == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        return self.get(rng.integers(len(self), size=batch_size))

    def get(self, indices: np.ndarray, horizon: int | None = None) -> EpisodeBatch:
        """The episodes at ``indices`` as a batch on the buffer's device, padded to ``horizon``
        steps (default: the longest of them)."""
        lengths = self.lengths[indices]
        horizon = int(lengths.max()) if horizon is None else horizon
        steps = np.arange(horizon)

        def tensor(name: str, length: int) -> th.Tensor:
            return th.as_tensor(self.storage[name][indices, :length], device=self.device)

        mask = th.as_tensor(steps[None, :] < lengths[:, None], device=self.device)
        terminated = tensor("terminated", horizon) & mask
        dones = th.as_tensor(steps[None, :] == lengths[:, None] - 1, device=self.device)
        return EpisodeBatch(
            observations={a: tensor(f"obs/{a}", horizon + 1) for a in self.agents},
            actions=tensor("actions", horizon),
            rewards=tensor("rewards", horizon),
            dones=dones,
            terminated=terminated,
            mask=mask,
            extras={name: tensor(name, horizon) for name in self.extra_names},
            lengths=th.as_tensor(lengths, device=self.device),
            indices=np.asarray(indices),
        )

    def cached(
        self, name: str, batch: EpisodeBatch, version: int, compute: Callable[[EpisodeBatch], th.Tensor]
    ) -> th.Tensor:
        """Per-step values ``(B, T, ...)`` derived from the episodes of ``batch``, valid while
        ``version`` stays the same: ``compute(episodes)`` runs only on the episodes not cached at
        ``version`` (padded to ``max_length``), and must depend on nothing but them and what
        ``version`` stands for. A batch not drawn from this buffer is computed directly."""
        if batch.indices is None:
            return compute(batch)
        cache = self._caches.setdefault(name, _Cache(np.full(self.capacity, -1, dtype=np.int64)))
        stale = np.unique(batch.indices[cache.version[batch.indices] != version])
        if len(stale):
            values = compute(self.get(stale, horizon=self.max_length))
            if values.is_floating_point():
                values = values.float()  # kept in float32 whatever autocast computed them in
            if cache.values is None:
                cache.values = values.new_zeros((self.capacity, *values.shape[1:]))
            cache.values[th.as_tensor(stale, device=values.device)] = values
            cache.version[stale] = version
        assert cache.values is not None
        return cache.values[th.as_tensor(batch.indices, device=cache.values.device), : batch.mask.shape[1]]

    def clear_cache(self) -> None:
        """Forget every cached value (e.g. the networks were replaced)."""
        self._caches.clear()


def observed_steps(batch: EpisodeBatch) -> th.Tensor:
    """Which of the batch's ``T + 1`` observations each episode has, ``(B, T + 1)`` bool: its
    ``length + 1`` first ones (the last is the final observation), not the padding after them."""
    horizon = next(iter(batch.observations.values())).shape[1]
    return th.arange(horizon, device=batch.lengths.device) <= batch.lengths[:, None]
