"""The Q-learning base (``common/q_learning.py``): cached target outputs, updates every
``train_freq`` finished episodes, the ``n_steps`` setting."""

from __future__ import annotations

import pytest
import torch as th
from helpers import spbmaze

from sb3_ctd import CTDL, IQL, OBL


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


def test_n_steps_is_validated_and_obl_refuses_it():
    with pytest.raises(ValueError, match="n_steps"):
        IQL("MlpLstmPolicy", spbmaze(), n_steps=0)
    with pytest.raises(ValueError, match="n_steps"):
        OBL("MlpLstmPolicy", spbmaze(), n_steps=3)
