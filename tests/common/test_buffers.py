"""Episode replay: padding, masks, sampling, the ring overwrite, extra fields and the collector."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from sb3_ctd.common.buffers import EpisodeReplayBuffer

OBS_DIMS = {"sender": 3, "receiver": 2}
EXTRA = {"mi": ((), np.dtype(np.float32)), "table": ((7, 3), np.dtype(np.float32))}


def episode(length: int, tag: float, terminated: bool = True) -> dict[str, np.ndarray]:
    """An episode in the collector's layout (``length + 1`` rows; per-step fields are zero in the
    last row, which only observations use) whose entries encode ``tag`` and the step."""
    steps = np.arange(length + 1, dtype=np.float32)
    done = np.zeros(length + 1, dtype=bool)
    done[length - 1] = terminated
    per_step = {
        "actions": np.stack([steps % 7, (steps + 1) % 7], axis=1).astype(np.int64),
        "rewards": tag + steps,
        "terminated": done,
        "mi": np.full(length + 1, tag, dtype=np.float32),
        "table": np.full((length + 1, 7, 3), tag, dtype=np.float32),
    }
    for value in per_step.values():
        value[length] = 0
    return {
        "obs/sender": np.repeat((tag + steps)[:, None], 3, axis=1),
        "obs/receiver": np.repeat((tag - steps)[:, None], 2, axis=1),
        **per_step,
        "length": np.array(length),
    }


def make_buffer(capacity: int = 3, max_length: int = 5) -> EpisodeReplayBuffer:
    return EpisodeReplayBuffer(capacity * max_length, max_length, OBS_DIMS, EXTRA)


def test_capacity_is_counted_in_whole_episodes():
    assert make_buffer(capacity=3, max_length=5).capacity == 3
    assert EpisodeReplayBuffer(10_000, 20, OBS_DIMS).capacity == 500


def test_batch_is_padded_to_the_longest_episode_with_masks():
    buffer = make_buffer()
    buffer.add(episode(2, tag=10.0, terminated=False))  # truncated: done but not terminated
    buffer.add(episode(4, tag=20.0))
    batch = buffer.get(np.array([0, 1]))
    assert batch.observations["sender"].shape == (2, 5, 3)  # T + 1 observations
    assert batch.observations["receiver"].shape == (2, 5, 2)
    assert batch.actions.shape == (2, 4, 2) and batch.actions.dtype == th.int64
    assert batch.rewards.shape == batch.mask.shape == batch.dones.shape == (2, 4)
    assert batch.lengths.tolist() == [2, 4]
    assert batch.mask.tolist() == [[True, True, False, False], [True, True, True, True]]
    assert batch.dones.tolist() == [[False, True, False, False], [False, False, False, True]]
    assert batch.terminated.tolist() == [[False] * 4, [False, False, False, True]]
    # the stored steps come back in order; padding is zero (final observation kept at index length)
    assert batch.rewards[0].tolist() == [10.0, 11.0, 0.0, 0.0]
    assert batch.observations["sender"][0, :, 0].tolist() == [10.0, 11.0, 12.0, 0.0, 0.0]
    assert batch.observations["receiver"][1, :, 0].tolist() == [20.0, 19.0, 18.0, 17.0, 16.0]


def test_extra_fields_are_stored_and_padded_like_core_fields():
    buffer = make_buffer()
    buffer.add(episode(3, tag=7.0))
    buffer.add(episode(1, tag=8.0))
    batch = buffer.get(np.array([1, 0]))
    assert set(batch.extras) == {"mi", "table"}
    assert batch.extras["mi"].shape == (2, 3) and batch.extras["table"].shape == (2, 3, 7, 3)
    assert batch.extras["mi"].tolist() == [[8.0, 0.0, 0.0], [7.0, 7.0, 7.0]]
    assert th.all(batch.extras["table"][0, 0] == 8.0) and th.all(batch.extras["table"][0, 1:] == 0.0)


def test_ring_overwrites_the_oldest_episode_and_clears_its_tail():
    buffer = make_buffer(capacity=2)
    buffer.add(episode(5, tag=1.0))
    buffer.add(episode(5, tag=2.0))
    assert len(buffer) == 2 and buffer.full and buffer.pos == 0
    buffer.add(episode(2, tag=3.0))  # replaces slot 0, which held a longer episode
    assert len(buffer) == 2 and buffer.pos == 1
    assert buffer.lengths.tolist() == [2, 5]
    stored = buffer.storage["rewards"][0]
    assert stored.tolist() == [3.0, 4.0, 0.0, 0.0, 0.0, 0.0]  # nothing of episode 1 survives
    assert buffer.storage["obs/sender"][0, :, 0].tolist() == [3.0, 4.0, 5.0, 0.0, 0.0, 0.0]
    batch = buffer.get(np.array([0]))
    assert batch.mask.shape == (1, 2)


def test_sampling_draws_only_filled_slots_and_covers_them():
    buffer = make_buffer(capacity=10)
    for tag in (100.0, 200.0, 300.0):
        buffer.add(episode(2, tag))
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(50):
        batch = buffer.sample(4, rng)
        assert batch.rewards.shape[0] == 4
        seen |= {float(r) for r in batch.rewards[:, 0]}
    assert seen == {100.0, 200.0, 300.0}


def test_sampling_is_reproducible_from_the_generator():
    buffer = make_buffer(capacity=10)
    for tag in range(6):
        buffer.add(episode(1 + tag % 3, float(tag)))
    a = buffer.sample(5, np.random.default_rng(3)).rewards
    b = buffer.sample(5, np.random.default_rng(3)).rewards
    assert th.equal(a, b)


def test_empty_buffer_and_bad_lengths_raise():
    buffer = make_buffer()
    with pytest.raises(RuntimeError, match="empty"):
        buffer.sample(1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="outside"):
        buffer.add(episode(6, tag=0.0))  # longer than max_length 5


def test_collector_builds_each_env_episode_and_restarts_it():
    buffer = make_buffer(capacity=4, max_length=3)
    collector = buffer.new_collector(n_envs=2)
    for t in range(2):
        step = {
            "obs/sender": np.full((2, 3), t, dtype=np.float32),
            "obs/receiver": np.full((2, 2), -t, dtype=np.float32),
            "actions": np.array([[t, 0], [0, t]]),
            "rewards": np.array([t, 10 + t], dtype=np.float32),
            "terminated": np.array([t == 1, False]),
            "mi": np.array([0.5, 0.25], dtype=np.float32),
            "table": np.zeros((2, 7, 3), dtype=np.float32),
        }
        collector.add(step)
    final = {"sender": np.full(3, 9.0), "receiver": np.full(2, -9.0)}
    done = collector.finish(0, final)
    assert int(done["length"]) == 2
    assert done["rewards"][:2].tolist() == [0.0, 1.0]
    assert done["obs/sender"][:, 0].tolist() == [0.0, 1.0, 9.0]  # the final observation at index length
    assert done["terminated"][:2].tolist() == [False, True]
    assert collector.t.tolist() == [0, 2]  # env 0 restarts, env 1 keeps going
    assert not collector.data["rewards"][0].any()
    buffer.add(done)
    assert buffer.get(np.array([0])).observations["sender"][0, -1, 0] == 9.0


def test_collector_refuses_an_episode_longer_than_the_limit():
    collector = make_buffer(max_length=1).new_collector(n_envs=1)
    step = {name: np.zeros((1, *shape), dtype) for name, (shape, dtype) in collector.fields.items()}
    collector.add(step)
    with pytest.raises(RuntimeError, match="episode_limit"):
        collector.add(step)


# ---------------------------------------------------------------------------- derived-value cache
class CountingCompute:
    """A derived value (the sender observations' first column) that records which episodes it saw."""

    def __init__(self) -> None:
        self.seen: list[list[int]] = []

    def __call__(self, batch) -> th.Tensor:
        self.seen.append(batch.lengths.tolist())
        return batch.observations["sender"][:, :-1, 0] * 2


def test_cache_computes_each_episode_once_per_version_and_matches_direct_computation():
    buffer = make_buffer(capacity=3)
    for length, tag in [(2, 10.0), (4, 20.0), (3, 30.0)]:
        buffer.add(episode(length, tag))
    compute = CountingCompute()
    batch = buffer.get(np.array([1, 0, 1]))
    values = buffer.cached("x", batch, 0, compute)
    assert th.equal(values, compute.__class__()(batch))  # same as computing on the batch itself
    assert sorted(compute.seen[0]) == [2, 4]  # episodes 0 and 1, each once
    buffer.cached("x", buffer.get(np.array([0, 2])), 0, compute)
    assert compute.seen[1] == [3]  # only episode 2 was new at version 0
    assert th.equal(buffer.cached("x", batch, 0, compute), values) and len(compute.seen) == 2
    buffer.cached("x", batch, 1, compute)  # a new version (a target copy) recomputes
    assert sorted(compute.seen[2]) == [2, 4]


def test_cache_forgets_an_overwritten_slot_and_is_not_pickled():
    import pickle

    buffer = make_buffer(capacity=2)
    buffer.add(episode(2, tag=10.0))
    buffer.add(episode(2, tag=20.0))
    compute = CountingCompute()
    buffer.cached("x", buffer.get(np.array([0, 1])), 0, compute)
    buffer.add(episode(3, tag=30.0))  # overwrites slot 0
    values = buffer.cached("x", buffer.get(np.array([0, 1])), 0, compute)
    assert compute.seen[-1] == [3]
    assert values[0, 0].item() == 60.0
    restored = pickle.loads(pickle.dumps(buffer))
    assert restored._caches == {}
    restored.cached("x", restored.get(np.array([0, 1])), 0, compute)
    assert sorted(compute.seen[-1]) == [2, 3]


def test_a_batch_not_from_the_buffer_is_computed_directly():
    buffer = make_buffer()
    buffer.add(episode(2, tag=10.0))
    batch = buffer.get(np.array([0]))._replace(indices=None)
    compute = CountingCompute()
    assert th.equal(buffer.cached("x", batch, 0, compute), compute.__class__()(batch))
    assert buffer._caches == {}
