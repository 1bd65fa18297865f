"""The learned MI source (``mi="learned"``): its model, its loss, the learners that use it on an env
without an exact MI source, saving it, and its error against PBMaze's exact MI."""

import dataclasses

import numpy as np
import pytest
import torch as th
from corridor import (
    LENGTH,
    LIMIT,
    N_SENDER,
    WAIT,
    CorridorEnv,
    CorridorMI,
    States,
    observe,
    step,
    token_tables,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_ctd import CTDL, CTDUL, IQLMI
from sb3_ctd.analysis import analyze
from sb3_ctd.analysis.mi_error import draw_mi_error, mi_error, replay_states
from sb3_ctd.channel.information import mutual_information_torch
from sb3_ctd.common.buffers import EpisodeBatch
from sb3_ctd.ctdl.learned_mi import (
    TokenModel,
    learned_tables_and_mi,
    token_model_loss,
)
from sb3_ctd.maze.config import PBMazeConfig

QUICK = dict(learning_starts=64, batch_size=8, buffer_size=2_000, seed=0)


class CorridorWithoutMI(CorridorEnv):
    """The corridor, its channel offering no exact MI source."""

    def __init__(self) -> None:
        super().__init__()
        self.channel = dataclasses.replace(self.channel, mi=None)


def corridors(n: int = 4) -> DummyVecEnv:
    return DummyVecEnv([CorridorWithoutMI for _ in range(n)])


def test_heard_tokens_are_the_columns_of_the_token_values():
    env = CorridorEnv()
    obs = th.tensor([[0.3, 0.0], [0.3, -1.0], [0.0, 1.0]])
    assert env.channel.token_ids(obs).tolist() == [0, 1, 2]


def test_the_token_model_gives_one_distribution_per_sender_action():
    model = TokenModel(joint_dim=5, n_sender_actions=4, n_tokens=3)
    tables, mi = learned_tables_and_mi(model, th.zeros(2, 6, 5))
    assert tables.shape == (2, 6, 4, 3) and mi.shape == (2, 6)
    np.testing.assert_allclose(tables.sum(-1).numpy(), 1.0, rtol=1e-6)
    uniform = th.full((2, 6, 4), 0.25)
    np.testing.assert_allclose(mi.numpy(), mutual_information_torch(tables, uniform).clamp_min(0).numpy())


def test_a_learner_without_an_exact_source_is_refused_unless_it_learns_one():
    with pytest.raises(ValueError, match="needs the env's mi capability"):
        CTDL("MlpLstmPolicy", corridors(), **QUICK)
    with pytest.raises(ValueError, match="mi must be one of"):
        CTDL("MlpLstmPolicy", corridors(), mi="estimated", **QUICK)
    CTDL("MlpLstmPolicy", corridors(), beta=0.0, kappa=0.0, **QUICK)  # no MI, no source needed


def corridor_batch(n_episodes: int, rng: np.random.Generator) -> EpisodeBatch:
    """Episodes of the corridor with a uniformly random sender and a receiver that always waits."""
    n, limit = n_episodes, LIMIT
    states = States(np.zeros(n, int), rng.integers(0, 2, n), np.zeros(n, int), np.zeros(n, int))
    obs = {"sender": [observe(states, 0)], "receiver": [observe(states, 1)]}
    actions = []
    for _ in range(limit):
        joint = np.stack([rng.integers(0, N_SENDER, n), np.full(n, WAIT)], axis=1)
        states, _, _ = step(states, joint[:, 0], joint[:, 1])
        actions.append(joint)
        obs["sender"].append(observe(states, 0))
        obs["receiver"].append(observe(states, 1))
    tensors = {agent: th.as_tensor(np.stack(o, axis=1)) for agent, o in obs.items()}
    zeros = th.zeros(n, limit)
    ends = th.zeros(n, limit, dtype=th.bool)
    ends[:, -1] = True
    return EpisodeBatch(
        tensors,
        th.as_tensor(np.stack(actions, axis=1)),
        zeros,
        ends,
        th.zeros_like(ends),
        th.ones(n, limit, dtype=th.bool),
        {},
        th.full((n,), limit),
    )


def test_the_token_model_learns_the_corridors_channel_from_its_episodes():
    """Trained on episodes alone, the model learns that only the booth's message actions make
    the receiver hear a token: its tables and MI match the corridor's exact ones."""
    rng = np.random.default_rng(0)
    th.manual_seed(0)
    model = TokenModel(LENGTH + 2 + 2, N_SENDER, 3)
    optimizer = th.optim.Adam(model.parameters(), lr=1e-2)
    channel = CorridorEnv().channel
    for _ in range(300):
        loss = token_model_loss(model, corridor_batch(32, rng), channel)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    cells = np.arange(LENGTH)
    states = States(cells, np.zeros(LENGTH, int), np.zeros(LENGTH, int), np.zeros(LENGTH, int))
    tables, mi = learned_tables_and_mi(
        model, th.as_tensor(np.concatenate([observe(states, 0), observe(states, 1)], -1))
    )
    np.testing.assert_allclose(tables.numpy(), token_tables(states), atol=0.02)
    np.testing.assert_allclose(mi.numpy(), CorridorMI().mi(states), atol=0.05)


def test_the_loss_is_the_cross_entropy_of_the_heard_token():
    model = IQLMI("MlpLstmPolicy", corridors(), mi="learned", **QUICK).learn(300)
    batch = model.replay_buffer.sample(4, np.random.default_rng(0))
    loss = token_model_loss(model.mi_model, batch, model.channel)
    log_probs = model.mi_model(th.cat([batch.observations["sender"], batch.observations["receiver"]], -1))
    expected, count = 0.0, 0
    for b in range(batch.actions.shape[0]):
        for t in range(int(batch.lengths[b])):
            token = int(model.channel.token_ids(batch.observations["receiver"][b, t + 1]))
            expected -= float(log_probs[b, t, batch.actions[b, t, 0], token])
            count += 1
    assert loss.item() == pytest.approx(expected / count, rel=1e-5)


@pytest.mark.parametrize(
    "cls, kwargs",
    [(CTDL, {}), (CTDUL, {"n_discovery_episodes": 60, "switch": "auto"})],
    ids=["CTDL", "CTDUL"],
)
def test_learners_with_a_learned_source_save_and_resume_it_exactly(tmp_path, cls, kwargs):
    model = cls("MlpLstmPolicy", corridors(), mi="learned", **QUICK, **kwargs).learn(1_000)
    assert model.channel.mi is None and model.mi_model is not None
    model.save(tmp_path / "model.zip")
    loaded = cls.load(tmp_path / "model.zip", env=corridors())
    for saved, restored in zip(model.mi_model.state_dict().values(), loaded.mi_model.state_dict().values()):
        assert th.equal(saved, restored)
    saved_moments = model.mi_model.optimizer.state_dict()["state"]
    restored_moments = loaded.mi_model.optimizer.state_dict()["state"]
    assert saved_moments.keys() == restored_moments.keys() and len(saved_moments) > 0
    for k in saved_moments:
        assert th.equal(saved_moments[k]["exp_avg"], restored_moments[k]["exp_avg"])
    loaded.learn(200, reset_num_timesteps=False)


def test_the_exact_mi_of_the_replay_is_what_the_exact_source_stored():
    """``replay_states`` reads each step's cells and decoy layout from its observations: on a
    maze whose decoys move every episode, its MI is the env's own, stored by an exact learner."""
    config = dataclasses.replace(PBMazeConfig.mpbmaze(noise=0.5), decoys=2, reinit_decoys=True)
    env = make_vec_env("sb3_ctd/PBMaze-v0", n_envs=4, seed=0, env_kwargs={"config": config})
    model = IQLMI("MlpLstmPolicy", env, exploration_initial_eps=1.0, **QUICK).learn(1_500)
    exact, _ = replay_states(model)
    stored = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    np.testing.assert_allclose(exact, stored.extras["mi"][stored.mask].numpy(), atol=1e-6)
    assert (exact > 0).any()


def test_mi_error_scores_the_heat_map_and_the_replay(tmp_path):
    env = make_vec_env("sb3_ctd/SPBMaze-v0", n_envs=4, seed=0)
    model = CTDL("MlpLstmPolicy", env, mi="learned", **QUICK).learn(600)
    result = mi_error(model)
    learned, exact = result["learned"], result["exact"]
    floor = np.isfinite(exact)
    assert learned.shape == (2, *exact.shape) and np.isfinite(learned[:, floor]).all()
    cell_errors = np.abs(learned - exact).max(axis=0)[floor]
    assert result["max_abs_bits"] == pytest.approx(cell_errors.max())
    assert result["mean_abs_bits"] == pytest.approx(cell_errors.mean())
    stored = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    assert result["replay_steps"] == int(stored.mask.sum())
    assert 0 <= result["replay_mean_abs_bits"] <= result["replay_max_abs_bits"]
    png = draw_mi_error(model, tmp_path / "mi_error.png")
    assert png.stat().st_size > 10_000 and png.with_suffix(".json").is_file()
    model.save(tmp_path / "model.zip")  # sb3-ctd analyze reports it (the replay is not saved)
    report = analyze([tmp_path / "model.zip"], n_episodes=4)["per_model"][0]["learned_mi"]
    assert report["max_abs_bits"] == pytest.approx(result["max_abs_bits"], abs=1e-6)
    assert report["replay_steps"] == 0 and report["replay_mean_abs_bits"] is None and "learned" not in report


def test_mi_error_refuses_a_model_without_a_learned_source():
    env = make_vec_env("sb3_ctd/SPBMaze-v0", n_envs=2, seed=0)
    with pytest.raises(ValueError, match="mi='learned'"):
        mi_error(CTDL("MlpLstmPolicy", env, **QUICK))


def test_ctdul_with_both_components_learned_trains_saves_and_resumes(tmp_path):
    env = make_vec_env("sb3_ctd/SPBMaze-v0", n_envs=4, seed=0)
    kwargs = dict(mi="learned", belief="learned", n_discovery_episodes=40, switch="fixed")
    model = CTDUL("MlpLstmPolicy", env, **QUICK, **kwargs).learn(1_200)
    assert model.stage == "utilization" and model.mi_model is not None and model.belief_model is not None
    model.save(tmp_path / "model.zip")
    loaded = CTDUL.load(tmp_path / "model.zip", env=make_vec_env("sb3_ctd/SPBMaze-v0", n_envs=4, seed=1))
    assert loaded.mi == "learned" and loaded.belief == "learned" and loaded.belief_model is not None
    loaded.learn(200, reset_num_timesteps=False)
