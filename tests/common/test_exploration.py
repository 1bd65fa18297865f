"""IQL, OBL and CTDL: exploration, target updates, learning runs, save/load (fresh process), errors."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import KVWriter, Logger

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd import CTDL, IQL, OBL
from sb3_ctd.common.targets import n_step_returns
from sb3_ctd.maze.core import AGENTS
from sb3_ctd.registry import make_env, make_model

# one thread: the suite runs beside other jobs on 2 cores, where torch's spinning threads
# make small LSTM updates 20x slower
th.set_num_threads(1)

TINY = {"learning_starts": 30, "batch_size": 2}


class Capture(KVWriter):
    """Keeps every dumped row of the SB3 logger."""

    def __init__(self) -> None:
        self.rows: list[dict] = []

    def write(self, key_values, key_excluded, step=0) -> None:
        self.rows.append(dict(key_values))


def captured(model) -> Capture:
    capture = Capture()
    model.set_logger(Logger(folder=None, output_formats=[capture]))
    return capture


def spbmaze() -> gym.Env:
    return gym.make("sb3_ctd/SPBMaze-v0")


# ---------------------------------------------------------------------------- exploration
def test_epsilon_is_one_during_warm_up_then_decays_linearly_to_the_floor():
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0)  # the paper's schedule is the default
    assert (model.learning_starts, model.exploration_decay, model.exploration_final_eps) == (1000, 1e-5, 0.1)
    for steps, eps in [(0, 1.0), (999, 1.0), (1000, 1.0), (1001, 1.0 - 1e-5), (51_000, 0.5), (91_000, 0.1)]:
        model.num_timesteps = steps
        assert model.exploration_rate == pytest.approx(eps, abs=1e-12), steps
    model.num_timesteps = 10**7
    assert model.exploration_rate == 0.1


def test_epsilon_greedy_actions_follow_the_rate():
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0)
    q = {a: th.randn(5000, 7) for a in AGENTS}
    greedy = np.stack([q[a].argmax(-1).numpy() for a in AGENTS], axis=1)
    model.num_timesteps = 10**7  # epsilon at its floor, 0.1
    actions = model._select_actions(q)
    # a random action equals the greedy one 1/7 of the time: P(not greedy) = 0.1 * 6/7
    assert np.mean(actions != greedy) == pytest.approx(0.1 * 6 / 7, abs=0.015)
    model.num_timesteps = 0
    assert np.mean(model._select_actions(q) != greedy) == pytest.approx(6 / 7, abs=0.02)


def test_temporally_extended_exploration_holds_each_random_action_for_zeta_steps():
    """With ``exploration_repeat=mu`` an exploratory action is held for n ~ Zeta(mu) steps: runs of
    one repeated action have the Zeta distribution's mean, plain epsilon's runs do not."""
    mu, n_envs, n_steps = 3.0, 2000, 60
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0, exploration_repeat=mu)
    model.num_timesteps = 0  # epsilon 1: every step explores
    q = {a: th.zeros(n_envs, 7) for a in AGENTS}
    model._last_episode_starts = np.zeros(n_envs, dtype=bool)
    model._last_episode_starts[0] = True
    actions = np.stack([model._select_actions(q) for _ in range(n_steps)])  # (T, envs, agents)
    # the first hold of each env and agent: its length is the first draw, or longer when the next
    # uniform action happens to repeat it (P = 1/7 per new draw)
    first_run = (np.cumprod(actions == actions[:1], axis=0)).sum(0).ravel()
    zeta_mean = sum(n ** (1 - mu) for n in range(1, 10_000)) / sum(n ** (-mu) for n in range(1, 10_000))
    expected = zeta_mean * 7 / 6  # the Zeta draw, extended by chance repeats of the next hold
    assert first_run.mean() == pytest.approx(expected, rel=0.06)
    plain = IQL("MlpLstmPolicy", spbmaze(), seed=0)
    plain.num_timesteps = 0
    plain_actions = np.stack([plain._select_actions(q) for _ in range(n_steps)])
    assert (np.cumprod(plain_actions == plain_actions[:1], axis=0)).sum(0).mean() == pytest.approx(
        7 / 6, rel=0.1
    )


def test_a_held_exploratory_action_ends_with_its_episode():
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0, exploration_repeat=1.01, exploration_final_eps=0.5)
    model.num_timesteps = 10**7  # epsilon 0.5
    q = {a: th.tensor([[0.0, 0, 0, 0, 0, 0, 9]]) for a in AGENTS}  # greedy: action 6
    model._last_episode_starts = np.array([False])
    model._held_exploration.steps = np.array([[5, 0]])
    model._held_exploration.actions = np.array([[2, 0]])
    assert model._select_actions(q)[0, 0] == 2  # held
    model._last_episode_starts = np.array([True])
    model._rng = np.random.default_rng(1)
    model.exploration_final_eps = 0.0  # no new holds: the new episode plays greedily
    model.exploration_initial_eps = 1e-12
    assert model._select_actions(q)[0].tolist() == [6, 6]


@pytest.mark.parametrize("mu", [1.0, 0.5, -2])
def test_exploration_repeat_must_be_a_zeta_exponent_above_one(mu):
    with pytest.raises(ValueError, match="exploration_repeat"):
        IQL("MlpLstmPolicy", spbmaze(), exploration_repeat=mu)


def test_obl_behaviour_is_pure_boltzmann_by_default_with_no_exploration_draws():
    """Without epsilon the behaviour draws exactly what pi_1 draws (the CTD results stay reproducible)."""
    model = OBL("MlpLstmPolicy", spbmaze(), seed=0)
    assert model.exploration_rate == 0.0
    q = {a: th.randn(50, 7) for a in AGENTS}
    state = model._rng.bit_generator.state
    pure = model._exploit_actions(q)
    model._rng.bit_generator.state = state
    np.testing.assert_array_equal(model._select_actions(q), pure)


def test_ctdl_explores_by_default_until_its_epsilon_has_decayed_and_ctdul_keeps_the_papers_rate():
    """CTDL's own defaults (chosen on MPBMaze) must not leak into CTDUL, whose results were measured
    at the paper's learning rate with its own discovery epsilon."""
    from sb3_ctd import CTDUL

    model = CTDL("MlpLstmPolicy", spbmaze(), seed=0)
    assert model.learning_rate == 1e-3
    for steps, rate in [(1000, 0.4), (21_000, 0.2), (41_000, 0.0), (10**6, 0.0)]:
        model.num_timesteps = steps
        assert model.exploration_rate == pytest.approx(rate)
    ctdul = CTDUL("MlpLstmPolicy", spbmaze(), seed=0)
    assert ctdul.learning_rate == 1e-4 and ctdul.discovery_initial_eps == 0.0
    assert ctdul.current_learning_rate == 1e-4 and ctdul.final_learning_rate is None


def test_final_learning_rate_is_a_step_schedule_in_env_steps_that_reaches_adam():
    model = IQL(
        "MlpLstmPolicy",
        spbmaze(),
        seed=0,
        learning_starts=20,
        batch_size=2,
        learning_rate=1e-3,
        final_learning_rate=2e-4,
        learning_rate_steps=100,
        train_freq=1,
    )
    model.learn(100)  # 80 steps after the warm-up: still the first rate
    assert [group["lr"] for group in model.policy.optimizer.param_groups] == [1e-3]
    model.learn(100, reset_num_timesteps=False)
    assert model.current_learning_rate == 2e-4
    assert [group["lr"] for group in model.policy.optimizer.param_groups] == [2e-4]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"learning_rate": lambda progress: 1e-3, "final_learning_rate": 1e-4}, "a number as learning_rate"),
        ({"final_learning_rate": 0.0}, "final_learning_rate must be > 0"),
        ({"final_learning_rate": 1e-4, "learning_rate_steps": -1}, "learning_rate_steps"),
    ],
)
def test_final_learning_rate_refuses_bad_input(kwargs, message):
    with pytest.raises(ValueError, match=message):
        IQL("MlpLstmPolicy", spbmaze(), **kwargs)


def test_obl_epsilon_mixes_uniform_play_into_its_boltzmann_behaviour():
    eps = {"exploration_initial_eps": 0.5, "exploration_final_eps": 0.2, "exploration_decay": 1e-4}
    model = OBL("MlpLstmPolicy", spbmaze(), seed=0, temperature=1e-3, **eps)  # pi_1 ~ greedy
    q = {a: th.randn(5000, 7) for a in AGENTS}
    greedy = np.stack([q[a].argmax(-1).numpy() for a in AGENTS], axis=1)
    for steps, rate in [(1000, 0.5), (2000, 0.4), (10**6, 0.2)]:
        model.num_timesteps = steps
        assert model.exploration_rate == pytest.approx(rate)
        assert np.mean(model._select_actions(q) != greedy) == pytest.approx(rate * 6 / 7, abs=0.02)


def test_obl_fictitious_partner_stays_pure_pi_1_under_epsilon():
    """Epsilon changes the real behaviour only: the pi_1 draws of fictitious steps ignore it."""
    eps = {"exploration_initial_eps": 1.0, "exploration_final_eps": 1.0}
    model = OBL("MlpLstmPolicy", spbmaze(), seed=0, temperature=1e-3, **eps)
    model.num_timesteps = 10**6
    q = th.rand(5000, 7) + 2 * th.nn.functional.one_hot(th.randint(0, 7, (5000,)), 7)  # a clear best
    np.testing.assert_array_equal(model._sample(q), q.argmax(-1).numpy())
    assert np.mean(model._select_actions({a: q for a in AGENTS}) != q.argmax(-1).numpy()[:, None]) > 0.8


@pytest.mark.parametrize("cls", [IQL, OBL, CTDL])
@pytest.mark.parametrize(
    "kwargs",
    [{"exploration_initial_eps": 1.5}, {"exploration_final_eps": -0.1}, {"exploration_decay": -1e-5}],
)
def test_bad_exploration_settings_are_clear_errors(cls, kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        cls("MlpLstmPolicy", spbmaze(), **kwargs)


def test_warm_up_actions_are_uniform_whatever_q_says():
    model = IQL("MlpLstmPolicy", make_env("SPBMaze-v0", 4, seed=0), seed=0, learning_starts=10**6)
    with th.no_grad():  # make one action overwhelmingly greedy: warm-up must ignore it
        for agent in AGENTS:
            model.policy.q_net[agent].value.bias.fill_(0.0)
            model.policy.q_net[agent].advantage.bias.copy_(th.tensor([0, 0, 0, 0, 100.0, 0, 0]))
    model.learn(800)
    actions = np.concatenate(
        [model.replay_buffer.get(np.array([i])).actions[0] for i in range(len(model.replay_buffer))]
    )
    counts = np.bincount(actions.ravel(), minlength=7) / actions.size
    np.testing.assert_allclose(counts, 1 / 7, atol=0.03)
    assert model._n_updates == 0


# ---------------------------------------------------------------------------- target networks
def test_targets_are_copied_every_target_update_interval_gradient_updates():
    model = IQL(
        "MlpLstmPolicy", spbmaze(), seed=0, target_update_interval=3, learning_starts=10**6, batch_size=4
    )
    model.learn(200)  # fill the replay without training
    assert model._n_updates == 0 and len(model.replay_buffer) > 0

    def same() -> bool:
        pairs = zip(model.policy.q_net.parameters(), model.policy.q_net_target.parameters())
        return all(th.equal(p, t) for p, t in pairs)

    model.train(gradient_steps=2, batch_size=4)
    assert model._n_updates == 2 and not same()
    model.train(gradient_steps=1, batch_size=4)
    assert model._n_updates == 3 and same()
    model.train(gradient_steps=1, batch_size=4)
    assert not same()


@pytest.mark.parametrize("cls", [IQL, CTDL])
def test_cached_target_outputs_train_like_recomputing_them_every_update(cls):
    """Target outputs are cached per episode between target copies; the updates must not change."""

    def trained(cache: bool):
        model = cls("MlpLstmPolicy", spbmaze(), seed=0, target_update_interval=4, learning_starts=10**6)
        model.learn(400)
        if not cache:
            model.replay_buffer.cached = lambda name, batch, version, compute: compute(batch)
        model.train(gradient_steps=10, batch_size=8)
        return [p.detach().clone() for p in model.policy.q_net.parameters()]

    for cached, direct in zip(trained(True), trained(False)):
        th.testing.assert_close(cached, direct, rtol=1e-4, atol=1e-5)


def test_train_freq_updates_every_n_finished_episodes():
    model = IQL(
        "MlpLstmPolicy", spbmaze(), seed=0, learning_starts=0, batch_size=2, train_freq=(3, "episode")
    )
    model.learn(300)
    assert model.train_freq == 3 and model._n_updates == model._episode_num // 3 > 0
    model = IQL(
        "MlpLstmPolicy", spbmaze(), seed=0, learning_starts=0, batch_size=2, train_freq=1, gradient_steps=2
    )
    model.learn(100)
    assert model._n_updates == 2 * model._episode_num


@pytest.mark.parametrize("train_freq", [0, -1, 1.5, (2, "step"), (2,), True])
def test_bad_train_freq_is_rejected(train_freq):
    with pytest.raises(ValueError, match="train_freq"):
        IQL("MlpLstmPolicy", spbmaze(), train_freq=train_freq)


@pytest.mark.parametrize("n_steps", [1, 2, 3, 25])
def test_n_step_returns_match_a_direct_sum_cut_at_the_end(n_steps):
    rng = np.random.default_rng(n_steps)
    lengths = [5, 3, 1]
    horizon, gamma = max(lengths), 0.9
    rewards = th.zeros(len(lengths), horizon)
    dones = th.zeros(len(lengths), horizon, dtype=th.bool)
    next_values = th.as_tensor(rng.normal(size=(len(lengths), horizon)), dtype=th.float32)
    for b, length in enumerate(lengths):
        rewards[b, :length] = th.as_tensor(rng.normal(size=length))
        dones[b, length - 1] = True
    got = n_step_returns(rewards, dones, next_values, gamma, n_steps)
    for b, length in enumerate(lengths):
        for t in range(length):
            last = min(t + n_steps, length)  # the sum stops at the episode's end, bootstrapped before it
            want = sum(gamma ** (i - t) * rewards[b, i] for i in range(t, last))
            if t + n_steps < length:
                want = want + gamma**n_steps * next_values[b, t + n_steps - 1]
            assert got[b, t].item() == pytest.approx(float(want), abs=1e-5)
    if n_steps == 1:
        th.testing.assert_close(got, rewards + gamma * (~dones).float() * next_values)


def test_n_steps_is_validated_and_obl_refuses_it():
    with pytest.raises(ValueError, match="n_steps"):
        IQL("MlpLstmPolicy", spbmaze(), n_steps=0)
    with pytest.raises(ValueError, match="n_steps"):
        OBL("MlpLstmPolicy", spbmaze(), n_steps=3)


# ---------------------------------------------------------------------------- learning runs
EXPECTED_KEYS = {
    "iql": {"train/sender_td_loss", "train/receiver_td_loss", "train/loss", "rollout/exploration_rate"},
    "iql_mi": {"train/sender_mi_loss", "train/sender_td_loss", "rollout/exploration_rate"},
    "obl": {"train/sender_td_loss", "train/receiver_td_loss", "train/loss"},
    "ctdl": {"train/sender_td_loss", "train/receiver_td_loss", "train/sender_mi_loss"},
}


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("algo", list(EXPECTED_KEYS))
def test_learners_train_and_log(algo, n_envs):
    model = make_model(algo, make_env("SPBMaze-v0", n_envs, seed=0), seed=0, **TINY)
    capture = captured(model)
    model.learn(160, log_interval=1)
    keys = set().union(*capture.rows)
    common = {"rollout/ep_rew_mean", "rollout/ep_len_mean", "time/episodes", "time/fps", "train/n_updates"}
    assert EXPECTED_KEYS[algo] | common <= keys
    assert model.num_timesteps >= 160 and model._n_updates > 0
    assert len(model.replay_buffer) == model._episode_num > 0
    losses = [row["train/loss"] for row in capture.rows if "train/loss" in row]
    assert losses and np.all(np.isfinite(losses))
    assert "train/receiver_mi_loss" not in keys  # the MI loss is the sender's


def test_obl_stores_fictitious_transitions_for_both_agents():
    model = OBL("MlpLstmPolicy", make_env("SPBMaze-v0", 2, seed=0), seed=0, **TINY)
    model.learn(100)
    batch = model.replay_buffer.get(np.arange(len(model.replay_buffer)))
    for agent in AGENTS:
        dim = model.observation_space[agent].shape[0]
        assert batch.extras[f"fict_obs/{agent}"].shape[-2:] == (2, dim)
        assert batch.extras[f"fict_rewards/{agent}"].shape[-1] == 2
    # the sender's observations never depend on the receiver: its fictitious ones are its real ones
    real_next = batch.observations["sender"][:, 1:]
    fictitious = batch.extras["fict_obs/sender"][:, :, 0]
    mask = batch.mask & ~batch.dones
    th.testing.assert_close(fictitious[mask], real_next[mask])


# ---------------------------------------------------------------------------- save / load
def observation_sequence(n_steps: int = 40) -> tuple[dict[str, np.ndarray], np.ndarray]:
    env = spbmaze()
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=1)
    seq, starts, start = [], [], True
    for _ in range(n_steps):
        seq.append(obs)
        starts.append(start)
        obs, _, terminated, truncated, _ = env.step(rng.integers(0, 7, size=2))
        start = terminated or truncated
        if start:
            obs, _ = env.reset()
    return {a: np.stack([o[a] for o in seq]) for a in AGENTS}, np.array(starts)


PREDICT_SCRIPT = textwrap.dedent(
    """
    import sys
    import numpy as np
    import sb3_ctd

    data = np.load(sys.argv[1])
    for name, model_path, out_path in zip(*[iter(sys.argv[2:])] * 3):
        model = getattr(sb3_ctd, name).load(model_path)  # no env: the maze config comes from the zip
        state, actions, probs = None, [], []
        for t in range(len(data["starts"])):
            obs = {"sender": data["sender"][t : t + 1], "receiver": data["receiver"][t : t + 1]}
            start = data["starts"][t : t + 1]
            probs.append(model.policy.action_probabilities(obs, state=state, episode_start=start)[0][0])
            action, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
            actions.append(action[0])
        np.savez(out_path, actions=np.array(actions), probs=np.array(probs))
    """
)
RELOADED = (IQL, CTDL)


def greedy_actions(model, observations, starts) -> dict[str, np.ndarray]:
    """Greedy joint actions and the policy's distributions along the sequence."""
    state, actions, probs = None, [], []
    for t in range(len(starts)):
        obs = {a: observations[a][t : t + 1] for a in AGENTS}
        probs.append(
            model.policy.action_probabilities(obs, state=state, episode_start=starts[t : t + 1])[0][0]
        )
        action, state = model.predict(obs, state=state, episode_start=starts[t : t + 1], deterministic=True)
        actions.append(action[0])
    return {"actions": np.array(actions), "probs": np.array(probs)}


@pytest.fixture(scope="module")
def reloaded(tmp_path_factory) -> dict[str, tuple[dict, dict]]:
    """Class name -> (greedy actions in this process, the same after loading in a fresh process)."""
    tmp = tmp_path_factory.mktemp("reload")
    observations, starts = observation_sequence()
    np.savez(tmp / "data.npz", starts=starts, **observations)
    expected, args = {}, [tmp / "data.npz"]
    for cls in RELOADED:
        model = cls("MlpLstmPolicy", spbmaze(), seed=0, learning_starts=20, batch_size=4, learning_rate=1e-2)
        initial = [p.clone() for p in model.policy.parameters()]
        model.learn(200)
        assert any(not th.equal(a, b) for a, b in zip(initial, model.policy.parameters()))  # trained
        model.save(tmp / f"{cls.__name__}.zip")
        expected[cls.__name__] = greedy_actions(model, observations, starts)
        args += [cls.__name__, tmp / f"{cls.__name__}.zip", tmp / f"{cls.__name__}.npz"]
    (tmp / "predict.py").write_text(PREDICT_SCRIPT)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, str(tmp / "predict.py"), *map(str, args)]
    subprocess.run(command, check=True, capture_output=True, env=env)
    return {name: (run, dict(np.load(tmp / f"{name}.npz"))) for name, run in expected.items()}


@pytest.mark.parametrize("cls", RELOADED, ids=lambda cls: cls.__name__)
def test_save_load_in_a_fresh_process_predicts_the_same_actions(cls, reloaded):
    expected, loaded = reloaded[cls.__name__]
    np.testing.assert_array_equal(loaded["actions"], expected["actions"])
    np.testing.assert_allclose(loaded["probs"], expected["probs"], rtol=1e-5, atol=1e-7)
    # the sequence exercises the networks: their distributions change along it
    assert np.ptp(expected["probs"], axis=0).max() > 1e-3


def test_replay_round_trip_and_mismatch(tmp_path: Path):
    model = IQL("MlpLstmPolicy", spbmaze(), seed=0, learning_starts=10**6)
    model.learn(100)
    model.save_replay_buffer(tmp_path / "replay.pkl")
    other = IQL("MlpLstmPolicy", spbmaze(), seed=1)
    other.load_replay_buffer(tmp_path / "replay.pkl")
    assert len(other.replay_buffer) == len(model.replay_buffer)
    np.testing.assert_array_equal(
        other.replay_buffer.storage["actions"], model.replay_buffer.storage["actions"]
    )
    obl = OBL("MlpLstmPolicy", spbmaze(), seed=0)
    with pytest.raises(ValueError, match="fields differ"):
        obl.load_replay_buffer(tmp_path / "replay.pkl")  # OBL stores fictitious fields too


@pytest.fixture(scope="module")
def saved_iql(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("iql") / "iql.zip"
    IQL("MlpLstmPolicy", spbmaze(), seed=0).save(path)
    return path


def test_loading_a_corrupt_or_truncated_file_is_a_clear_error(saved_iql: Path, tmp_path: Path):
    garbage = tmp_path / "garbage.zip"
    garbage.write_bytes(b"not a zip at all")
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(saved_iql.read_bytes()[: saved_iql.stat().st_size // 2])
    for path in (garbage, truncated):
        with pytest.raises(ValueError, match=str(path.name)):
            IQL.load(path)


def test_loading_a_model_of_another_algorithm_is_a_clear_error(saved_iql: Path):
    with pytest.raises(ValueError, match="a IQL model, not a CTDL model"):
        CTDL.load(saved_iql)
    with pytest.raises(ValueError, match="not a OBL model"):
        OBL.load(saved_iql, env=spbmaze())


def test_loading_with_a_mismatched_env_is_a_clear_error(saved_iql: Path):
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        IQL.load(saved_iql, env=gym.make("sb3_ctd/MPBMaze-v0"))
    assert IQL.load(saved_iql, env=spbmaze()).maze_config.sender_length == 8


class LookAlike(gym.Env):
    """PBMaze's spaces without a maze behind them."""

    def __init__(self) -> None:
        self.observation_space = spbmaze().observation_space
        self.action_space = spbmaze().action_space


def test_an_env_without_a_pbmaze_config_is_refused():
    with pytest.raises(ValueError, match="needs a PBMaze environment"):
        IQL("MlpLstmPolicy", LookAlike())


def test_loading_a_foreign_sb3_model_names_it(tmp_path: Path):
    from stable_baselines3 import DQN

    path = tmp_path / "dqn.zip"
    DQN("MlpPolicy", "CartPole-v1", learning_starts=0).save(path)
    with pytest.raises(ValueError, match="a DQN model, not a IQL model"):
        IQL.load(path)


def test_set_random_seed_reseeds_the_learners_own_generator():
    model = IQL("MlpLstmPolicy", gym.make("sb3_ctd/SPBMaze-v0"), seed=0)
    model.set_random_seed(7)
    first = model._rng.random(3)
    model.set_random_seed(7)
    assert np.array_equal(first, model._rng.random(3))
    model.set_random_seed(8)
    assert not np.array_equal(first, model._rng.random(3))
