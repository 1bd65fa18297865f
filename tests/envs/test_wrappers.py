"""SingleAgentView, JointActionWrapper and MIRewardWrapper on the central env and on each other."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env as gym_check_env
from helpers import MI_NOISELESS, spbmaze
from sb3_contrib import RecurrentPPO
from stable_baselines3 import DQN, PPO
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_ctd  # noqa: F401  (registers the environments)
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.envs.wrappers import JointActionWrapper, MIRewardWrapper, SingleAgentView, as_action
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import HINT_DOWN, HINT_UP, LEFT, NOOP, RIGHT


def check_wrapped(env: gym.Env) -> None:
    """Both env checkers, every warning an error except gymnasium's note that ``env`` is wrapped."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version")
        gym_check_env(env)
        sb3_check_env(env)


# ---------------------------------------------------------------------- as_action


@pytest.mark.parametrize(
    "value", [3, np.int64(3), np.int8(3), np.array(3), np.array([3]), 3.0, np.float32(3)]
)
def test_as_action_accepts_integral_scalars(value):
    assert as_action(value, 7) == 3 and type(as_action(value, 7)) is int


@pytest.mark.parametrize(
    "value",
    [7, -1, 1.5, float("nan"), float("inf"), True, np.bool_(True), "3", None, [1, 2], np.zeros((1, 1)), {}],
)
def test_as_action_rejects_the_rest(value):
    with pytest.raises(ValueError, match="my action"):
        as_action(value, 7, "my action")


# ---------------------------------------------------------------------- SingleAgentView


@pytest.mark.parametrize("agent", ["sender", "receiver"])
def test_single_agent_view_passes_the_env_checkers(agent):
    check_wrapped(SingleAgentView(spbmaze(), agent))
    view = SingleAgentView(spbmaze(), agent)
    assert view.observation_space == spbmaze().observation_space[agent]
    assert view.action_space == spaces.Discrete(7)


def test_single_agent_view_is_the_central_env_with_the_partner_filled_in():
    """A scripted partner: the view's obs, rewards and infos equal the central env's for the joint action."""
    central, view = PBMazeEnv(), SingleAgentView(PBMazeEnv(), "receiver", partner=lambda obs: RIGHT)
    obs, info = view.reset(seed=4)
    cobs, cinfo = central.reset(seed=4)
    assert np.array_equal(obs, cobs["receiver"]) and info == cinfo
    for action in [LEFT, LEFT, NOOP, NOOP, RIGHT]:
        obs, reward, terminated, truncated, info = view.step(action)
        cobs, creward, cterm, ctrunc, cinfo = central.step((RIGHT, action))
        assert np.array_equal(obs, cobs["receiver"]) and reward == creward
        assert (terminated, truncated) == (cterm, ctrunc) and info.keys() == cinfo.keys()
        assert info["sender_pos"] == cinfo["sender_pos"] and info["mi"] == cinfo["mi"]
    assert info["sender_pos"] == (7, 1)  # the scripted sender walked to its booth


def test_a_callable_partner_sees_its_own_observation():
    seen = []

    def sender(obs: np.ndarray) -> int:
        seen.append(obs.copy())
        return HINT_DOWN

    view = SingleAgentView(PBMazeEnv(), "receiver", partner=sender)
    view.reset(seed=0)
    central = PBMazeEnv()
    cobs, _ = central.reset(seed=0)
    expected = [cobs["sender"]]
    for _ in range(3):
        view.step(NOOP)
        expected.append(central.step((HINT_DOWN, NOOP))[0]["sender"])
    assert len(seen) == 3 and all(np.array_equal(s, e) for s, e in zip(seen, expected))
    assert seen[0].shape == view.env.observation_space["sender"].shape  # the sender's, not the receiver's


def test_a_model_partner_is_queried_deterministically():
    class Model:
        def __init__(self):
            self.calls = []

        def predict(self, obs, deterministic=False):
            self.calls.append((obs.shape, deterministic))
            return np.array(LEFT), None

    model = Model()
    view = SingleAgentView(PBMazeEnv(), "sender", partner=model)
    view.reset(seed=0)
    _, _, _, _, info = view.step(NOOP)
    assert model.calls == [((view.env.observation_space["receiver"].shape[0],), True)]
    assert info["receiver_pos"] == (1, 1)


def test_a_recurrent_partner_carries_its_state_over_the_episode():
    class Recurrent:
        def __init__(self):
            self.calls = []

        def predict(self, obs, state=None, episode_start=None, deterministic=False):
            self.calls.append((state, bool(episode_start[0]), deterministic))
            return np.array(NOOP), (0 if state is None else state + 1)

    model = Recurrent()
    view = SingleAgentView(PBMazeEnv(), "sender", partner=model)
    for _ in range(2):
        view.reset(seed=0)
        for _ in range(3):
            view.step(NOOP)
    expected = [(None, True, True), (0, False, True), (1, False, True)]
    assert model.calls == expected * 2  # the state restarts at every reset


@pytest.mark.parametrize("algo", [PPO, RecurrentPPO])
def test_sb3_models_as_partners(algo):
    """The view plays the model's deterministic action for the receiver (its recurrent state carried
    over the episode): the central env stepped with those actions sees the same everything."""
    recurrent = algo is RecurrentPPO
    policy = "MlpLstmPolicy" if recurrent else "MlpPolicy"
    receiver = algo(policy, SingleAgentView(spbmaze(), "receiver"), n_steps=16, batch_size=16, seed=0)
    view = SingleAgentView(spbmaze(), "sender", partner=receiver)
    central = PBMazeEnv()
    obs, _ = view.reset(seed=0)
    cobs, _ = central.reset(seed=0)
    rng = np.random.default_rng(0)
    state, start, done = None, np.ones(1, dtype=bool), False
    while not done:
        kwargs = {"state": state, "episode_start": start} if recurrent else {}
        action, state = receiver.predict(cobs["receiver"], deterministic=True, **kwargs)
        start = np.zeros(1, dtype=bool)
        sender_action = int(rng.integers(7))
        obs, reward, terminated, truncated, info = view.step(sender_action)
        cobs, creward, cterm, ctrunc, cinfo = central.step((sender_action, int(action)))
        assert np.array_equal(obs, cobs["sender"]) and reward == creward
        assert (terminated, truncated) == (cterm, ctrunc) and info["receiver_pos"] == cinfo["receiver_pos"]
        done = terminated or truncated


def test_random_partner_is_seeded_by_reset():
    def trajectory(seed: int) -> list:
        view = SingleAgentView(spbmaze(), "sender")
        view.reset(seed=seed)
        positions = []
        for _ in range(3):  # three episodes: the partner's generator carries on across resets
            for _ in range(20):
                *_, terminated, truncated, info = view.step(NOOP)
                positions.append(info["receiver_pos"])
                if terminated or truncated:
                    break
            view.reset()
        return positions

    assert trajectory(0) == trajectory(0)
    assert trajectory(0) != trajectory(1)
    assert len(set(trajectory(0))) > 1  # the partner moves


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"agent": "listener"}, "agent"),
        ({"agent": 0}, "agent"),
        ({"agent": "sender", "partner": 3}, "partner"),
    ],
)
def test_single_agent_view_validates_its_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SingleAgentView(spbmaze(), **kwargs)


@pytest.mark.parametrize("wrapper", [SingleAgentView, JointActionWrapper])
def test_action_wrappers_need_the_central_env(wrapper):
    args = ("sender",) if wrapper is SingleAgentView else ()
    with pytest.raises(ValueError, match="central PBMaze env"):
        wrapper(gym.make("CartPole-v1"), *args)
    with pytest.raises(ValueError, match="central PBMaze env"):
        wrapper(JointActionWrapper(spbmaze()), *args)


@pytest.mark.parametrize("action", [7, -1, 1.5, True, np.True_, "LEFT", None, np.array([1, 2])])
def test_single_agent_view_rejects_bad_actions(action):
    view = SingleAgentView(spbmaze(), "receiver")
    view.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        view.step(action)


def test_step_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="reset"):
        SingleAgentView(spbmaze(), "receiver").step(NOOP)


# ---------------------------------------------------------------------- JointActionWrapper


def test_joint_action_is_7_sender_plus_receiver():
    env = JointActionWrapper(PBMazeEnv())
    assert env.action_space == spaces.Discrete(49) and env.observation_space == PBMazeEnv().observation_space
    assert [env.action(a) for a in (0, 6, 7, 48)] == [(0, 0), (0, 6), (1, 0), (6, 6)]
    central = PBMazeEnv()
    env.reset(seed=0)
    central.reset(seed=0)
    for a in (7 * RIGHT + LEFT, 7 * RIGHT + LEFT, 7 * RIGHT + NOOP, 7 * HINT_DOWN + RIGHT):
        obs, reward, _, _, info = env.step(np.int64(a))
        cobs, creward, _, _, cinfo = central.step(divmod(a, 7))
        assert info["sender_pos"] == cinfo["sender_pos"] and info["receiver_pos"] == cinfo["receiver_pos"]
        assert all(np.array_equal(obs[k], cobs[k]) for k in obs) and reward == creward
    assert info["message_delivered"]


def test_joint_action_wrapper_checkers_and_bad_actions():
    check_wrapped(JointActionWrapper(spbmaze()))
    env = JointActionWrapper(spbmaze())
    env.reset(seed=0)
    for action in (49, -1, 2.5, True, np.False_, "7", np.array([1, 2])):
        with pytest.raises(ValueError, match="action"):
            env.step(action)


@pytest.mark.parametrize(
    "action", [(True, 0), (0, np.True_), (1.5, 0), (1, 2, 3), [1], 3, np.array([[1, 2]]), {0: 1, 1: 2}]
)
def test_mi_reward_wrapper_rejects_bad_actions(action):
    env = MIRewardWrapper(spbmaze())
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


# ---------------------------------------------------------------------- MIRewardWrapper


def shaped_and_plain(make, actions, beta: float = 2.0) -> tuple[list, list]:
    """Rewards and infos of the same trajectory with and without the MI reward."""
    out = []
    for env in (MIRewardWrapper(make(), beta=beta), make()):
        env.reset(seed=0)
        out.append([env.step(a)[1:] for a in actions])
    return out[0], out[1]


STACKS = {
    "central": (spbmaze, [(RIGHT, LEFT), (RIGHT, LEFT), (RIGHT, NOOP), (HINT_DOWN, NOOP), (NOOP, NOOP)]),
    "joint": (
        lambda: JointActionWrapper(spbmaze()),
        [7 * RIGHT + LEFT] * 2 + [7 * RIGHT + NOOP, 7 * NOOP, 7 * LEFT],
    ),
    "sender view": (
        lambda: SingleAgentView(spbmaze(), "sender", partner=lambda obs: LEFT),
        [RIGHT, RIGHT, RIGHT, HINT_DOWN, NOOP],
    ),
}


@pytest.mark.parametrize(("make", "actions"), STACKS.values(), ids=STACKS.keys())
def test_mi_reward_is_added_on_every_stack(make, actions):
    shaped, plain = shaped_and_plain(make, actions, beta=1.5)
    mis = [info["mi"] for *_, info in plain]
    assert max(mis) == pytest.approx(MI_NOISELESS, abs=1e-12)  # the trajectories do use the channel
    for (r, term, trunc, info), (r0, term0, trunc0, info0) in zip(shaped, plain):
        assert r == pytest.approx(r0 + 1.5 * info0["mi"]) and info["task_reward"] == r0
        assert (term, trunc) == (term0, trunc0)


def test_mi_reward_on_a_costly_booth_is_shaped_on_top_of_the_cost():
    env = MIRewardWrapper(gym.make("sb3_ctd/MPBMaze-v0"), beta=2.0)
    env.reset(seed=0)
    env.step((RIGHT, LEFT))  # both on booths: the costly one (4, 1)
    _, reward, *_, info = env.step((HINT_UP, NOOP))
    # the costly booth is noiseless: the MI of a perfect channel, on top of the booth's cost
    assert info["mi"] == pytest.approx(MI_NOISELESS, abs=1e-12)
    assert info["task_reward"] == pytest.approx(-0.4) and reward == pytest.approx(-0.4 + 2 * MI_NOISELESS)


@pytest.mark.parametrize("beta", [float("nan"), float("inf"), "2", None, True, [2.0]])
def test_beta_must_be_a_finite_float(beta):
    with pytest.raises(ValueError, match="beta"):
        MIRewardWrapper(spbmaze(), beta=beta)


def test_mi_reward_wrapper_refuses_an_env_that_is_not_a_pbmaze_at_construction():
    with pytest.raises(
        ValueError, match=r"^MIRewardWrapper needs a PBMaze env \(its info\['mi'\]\), got CartPoleEnv$"
    ):
        MIRewardWrapper(gym.make("CartPole-v1"))


def test_wrappers_are_recorded_in_the_spec_and_rebuild():
    env = MIRewardWrapper(JointActionWrapper(spbmaze()), beta=1.5)
    names = [(w.name, w.kwargs) for w in env.spec.additional_wrappers]
    assert names == [("JointActionWrapper", {}), ("MIRewardWrapper", {"beta": 1.5})]
    rebuilt = gym.make(env.spec)
    assert isinstance(rebuilt, MIRewardWrapper) and rebuilt.beta == 1.5
    assert rebuilt.action_space == spaces.Discrete(49)


def test_sb3_learns_on_the_wrapped_envs():
    """SB3's DQN and PPO train on the shaped joint-action and single-agent envs: their networks
    take gradient steps (the shaping itself is checked step by step above)."""
    joint = DQN(
        "MultiInputPolicy",
        MIRewardWrapper(JointActionWrapper(spbmaze())),
        learning_starts=50,
        buffer_size=1_000,
        seed=0,
    )
    before = [p.detach().clone() for p in joint.q_net.parameters()]
    joint.learn(200)
    assert any(not th.equal(a, b) for a, b in zip(before, joint.q_net.parameters()))  # trained
    single = PPO(
        "MlpPolicy",
        MIRewardWrapper(SingleAgentView(spbmaze(), "sender")),
        n_steps=64,
        batch_size=32,
        n_epochs=2,
        seed=0,
    )
    before = [p.detach().clone() for p in single.policy.parameters()]
    single.learn(128)
    assert any(not th.equal(a, b) for a, b in zip(before, single.policy.parameters()))
    assert joint.num_timesteps == 200 and single.num_timesteps == 128


def test_decoy_redraws_through_every_wrapper():
    def make() -> gym.Env:
        return gym.make("sb3_ctd/PBMaze-v0", config=PBMazeConfig.mpbmaze(reinit_decoys=True, decoys=2))

    check_wrapped(MIRewardWrapper(SingleAgentView(make(), "sender")))
    check_wrapped(MIRewardWrapper(JointActionWrapper(make())))
