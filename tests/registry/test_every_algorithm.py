"""Every entry of the algorithm registry (``sb3_ctd.registry.ALGORITHMS``), built by the registry on
SPBMaze with tiny networks: it trains a few hundred steps on true episodes of the maze and logs its
losses, ``evaluate`` reports its greedy play, saving and loading (in this process and in a fresh
one) give back the same policy, and the seed fixes the whole run.

A new entry is covered by registering it; ``helpers.quick_overrides`` makes it cheap.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch as th
from helpers import (
    assert_episodes_follow_the_maze,
    captured,
    greedy_actions,
    greedy_episodes,
    quick_overrides,
    random_rollout,
    spbmaze,
    spbmaze_vec,
    stack,
)

from sb3_ctd import evaluate
from sb3_ctd.common.buffers import EpisodeReplayBuffer
from sb3_ctd.common.docs import init_parameters
from sb3_ctd.maze.core import AGENTS
from sb3_ctd.registry import ALGORITHMS, get_algorithm, hyperparameters, load_model, make_model

NAMES = list(ALGORITHMS)
CLASSES = sorted({spec.cls for spec in ALGORITHMS.values()}, key=lambda cls: cls.__name__)
STEPS = 200
N_ENVS = 2
TD_LOSSES = {f"{a}_td_loss" for a in AGENTS}
#: the losses an entry logs: each agent's TD loss (every Q-learner's, and so any new entry's
#: unless it is listed here with its own)
LOSSES = {
    "iql_mi": TD_LOSSES | {"sender_mi_loss"},
    "ctdl": TD_LOSSES | {"sender_mi_loss"},
    "ctdul": TD_LOSSES | {"sender_mi_loss"},
    "ctdl_iql": TD_LOSSES | {"sender_mi_loss"},
    "iql_mi_dial": TD_LOSSES | {"sender_mi_loss"},
    "qmix": {"td_loss"},
    "maa2c": {"critic_loss", *(f"{a}_{kind}_loss" for a in AGENTS for kind in ("actor", "entropy"))},
}


def train(name: str, seed: int, steps: int = STEPS):
    """Entry ``name`` built by the registry (its env overrides on the training env) and trained
    ``steps`` env steps; with its logs, its initial weights and every episode it stored."""
    model = make_model(name, spbmaze_vec(N_ENVS, seed=None, algo=name), seed=seed, **quick_overrides(name))
    capture = captured(model)
    initial = {k: v.clone() for k, v in model.policy.state_dict().items()}
    episodes = []
    store = model._store_episode

    def keep(episode):
        episodes.append({k: np.array(v, copy=True) for k, v in episode.items()})
        store(episode)

    model._store_episode = keep
    model.learn(steps, log_interval=1)
    del model._store_episode
    return model, capture, initial, episodes


@pytest.fixture(scope="module")
def trained():
    """name -> what :func:`train` gives with seed 0, trained once per module."""
    runs = {}

    def get(name: str):
        if name not in runs:
            runs[name] = train(name, seed=0)
        return runs[name]

    return get


@pytest.fixture(scope="module")
def observations() -> tuple[dict[str, np.ndarray], np.ndarray]:
    """40 steps of random play on SPBMaze (two episodes and the start of a third)."""
    obs, starts = random_rollout(spbmaze(), 40, seed=1)
    assert starts.sum() >= 2
    return stack(obs), starts


# ---------------------------------------------------------------------------- training
@pytest.mark.parametrize("name", NAMES)
def test_trains_on_true_episodes_of_the_maze_and_logs_its_losses(name, trained):
    model, capture, initial, episodes = trained(name)
    spec = get_algorithm(name)
    assert type(model) is spec.cls and model.num_timesteps == STEPS
    for key, value in spec.env_overrides.items():  # the training env is the entry's
        assert getattr(model.env_identity, key) == value
    assert model._n_updates > 0
    state = model.policy.state_dict()
    assert any(not th.equal(state[k], initial[k]) for k in state if ".q_net." in f".{k}")  # trained
    # every finished episode was stored whole, and is an episode the maze can produce
    assert len(episodes) == model._episode_num > 0
    limit = model.channel.episode_limit
    dims = {a: model.observation_space[a].shape[0] for a in AGENTS}
    stored = EpisodeReplayBuffer(len(episodes) * limit, limit, dims, model._extra_fields())
    for episode in episodes:
        stored.add(episode)
    assert assert_episodes_follow_the_maze(stored, model.env_identity) == len(episodes)
    # the logs: the episode loop's statistics, and the loss as the sum of the named losses
    keys = set().union(*capture.rows)
    assert {"rollout/ep_rew_mean", "rollout/ep_len_mean", "time/episodes", "train/n_updates"} <= keys
    losses = LOSSES.get(name, TD_LOSSES)
    assert {f"train/{loss}" for loss in losses} <= keys
    rows = [row for row in capture.rows if "train/loss" in row]
    assert rows
    for row in rows:
        parts = [v for k, v in row.items() if k.startswith("train/") and k.endswith("_loss")]
        assert row["train/loss"] == pytest.approx(sum(parts), rel=1e-5, abs=1e-7)
    if hasattr(model, "stage"):  # CTDUL's entries went through both stages
        assert model.stage == "utilization" and model.switch_episode == 8


@pytest.mark.parametrize("name", NAMES)
def test_evaluate_reports_the_greedy_play(name, trained):
    model = trained(name)[0]
    metrics = evaluate(model, spbmaze(), n_eval_episodes=6, seed=0)
    episodes = greedy_episodes(model, spbmaze(), 6, seed=0)
    for ret, length in episodes:
        assert ret in (1.0, -0.5, 0.0) and 1 <= length <= 20
        assert ret != 0.0 or length == 20  # no reward: no exit, the episode ran to its limit
    returns, lengths = zip(*episodes)
    assert metrics["n_episodes"] == 6 and math.isfinite(metrics["mean_return"])
    assert metrics["mean_return"] == pytest.approx(np.mean(returns))
    assert metrics["std_return"] == pytest.approx(np.std(returns))
    assert metrics["mean_length"] == pytest.approx(np.mean(lengths))


# ---------------------------------------------------------------------------- save / load
def assert_same_policy(loaded, model, observations) -> None:
    expected = greedy_actions(model, *observations)
    assert np.ptp(expected["probs"], axis=0).max() > 1e-3  # the sequence moves the networks
    got = greedy_actions(loaded, *observations)
    np.testing.assert_array_equal(got["actions"], expected["actions"])
    np.testing.assert_allclose(got["probs"], expected["probs"], rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("name", NAMES)
def test_save_then_load_give_the_same_policy(name, trained, observations, tmp_path):
    model = trained(name)[0]
    path = tmp_path / f"{name}.zip"
    model.save(path)
    for loaded in (type(model).load(path), load_model(path)):
        assert type(loaded) is type(model) and loaded.env_identity == model.env_identity
        assert_same_policy(loaded, model, observations)
        state, again = model.policy.state_dict(), loaded.policy.state_dict()
        assert state.keys() == again.keys() and all(th.equal(state[k], again[k]) for k in state)
        assert hyperparameters(loaded) == hyperparameters(model)
        assert loaded.num_timesteps == model.num_timesteps and loaded._n_updates == model._n_updates


FRESH_PROCESS = textwrap.dedent(
    """
    import sys

    import numpy as np

    from sb3_ctd.registry import load_model

    data = np.load(sys.argv[1])
    for path, out in zip(*[iter(sys.argv[2:])] * 2):
        model = load_model(path)  # no env: the maze comes from the file
        state, actions, probs = None, [], []
        for t in range(len(data["starts"])):
            obs = {"sender": data["sender"][t : t + 1], "receiver": data["receiver"][t : t + 1]}
            start = data["starts"][t : t + 1]
            probs.append(model.policy.action_probabilities(obs, state=state, episode_start=start)[0][0])
            action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
            actions.append(action[0])
        np.savez(out, actions=np.array(actions), probs=np.array(probs))
    """
)


@pytest.fixture(scope="module")
def fresh_process(trained, observations, tmp_path_factory) -> dict[str, dict[str, np.ndarray]]:
    """name -> the greedy actions and distributions of the entry's saved model loaded by
    ``load_model`` in one fresh Python process."""
    tmp = tmp_path_factory.mktemp("fresh")
    obs, starts = observations
    np.savez(tmp / "data.npz", starts=starts, **obs)
    args = [sys.executable, str(tmp / "predict.py"), str(tmp / "data.npz")]
    for name in NAMES:
        trained(name)[0].save(tmp / f"{name}.zip")
        args += [str(tmp / f"{name}.zip"), str(tmp / f"{name}.npz")]
    (tmp / "predict.py").write_text(FRESH_PROCESS)
    subprocess.run(args, check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return {name: dict(np.load(tmp / f"{name}.npz")) for name in NAMES}


@pytest.mark.parametrize("name", NAMES)
def test_a_fresh_process_loads_the_same_policy(name, trained, observations, fresh_process):
    expected = greedy_actions(trained(name)[0], *observations)
    np.testing.assert_array_equal(fresh_process[name]["actions"], expected["actions"])
    np.testing.assert_allclose(fresh_process[name]["probs"], expected["probs"], rtol=1e-5, atol=1e-7)


# ---------------------------------------------------------------------------- seeding
@pytest.mark.parametrize("name", NAMES)
def test_the_seed_fixes_the_run(name, trained):
    """The model's seed alone (the envs are left unseeded) fixes the weights, the envs' episodes and
    the learner's own draws: the same seed trains the same weights on the same episodes; another
    seed starts from other weights and plays other episodes."""
    model, _, initial, episodes = trained(name)
    again, _, _, same_episodes = train(name, seed=0)
    state, same = model.policy.state_dict(), again.policy.state_dict()
    assert all(th.equal(state[k], same[k]) for k in state)
    assert len(same_episodes) == len(episodes)
    for a, b in zip(episodes, same_episodes):
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    other, _, other_initial, other_episodes = train(name, seed=1, steps=100)
    assert any(not th.equal(initial[k], other_initial[k]) for k in initial)
    assert other_episodes and not np.array_equal(other_episodes[0]["actions"], episodes[0]["actions"])


# ---------------------------------------------------------------------------- the entries
def test_an_entry_refuses_an_env_without_its_overrides():
    with pytest.raises(ValueError, match="make_env"):
        make_model("iql_ir", spbmaze_vec(1), seed=0)


@pytest.mark.parametrize("cls", CLASSES, ids=lambda cls: cls.__name__)
def test_every_constructor_parameter_is_documented_in_the_class_docstring(cls):
    names = set(init_parameters(cls)) - {"_init_setup_model"}
    missing = sorted(name for name in names if f":param {name}:" not in cls.__doc__)
    assert not missing, f"{cls.__name__} does not document {missing}"
    assert ":param kwargs" not in cls.__doc__
