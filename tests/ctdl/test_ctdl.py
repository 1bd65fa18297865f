"""CTDL (OBL + the MI reward and loss): its exploration defaults, which must not leak into CTDUL,
and the MI reward counted once."""

from __future__ import annotations

import pytest
from helpers import spbmaze

from sb3_ctd import CTDL, CTDUL, IQL, MIRewardWrapper


def test_ctdl_explores_by_default_until_its_epsilon_has_decayed_and_ctdul_keeps_the_papers_rate():
    """CTDL's own defaults (chosen on MPBMaze) must not leak into CTDUL, whose results were measured
    at the paper's learning rate with its own discovery epsilon."""
    model = CTDL("MlpLstmPolicy", spbmaze(), seed=0)
    assert model.learning_rate == 1e-3
    for steps, rate in [(1000, 0.4), (21_000, 0.2), (41_000, 0.0), (10**6, 0.0)]:
        model.num_timesteps = steps
        assert model.exploration_rate == pytest.approx(rate)
    ctdul = CTDUL("MlpLstmPolicy", spbmaze(), seed=0)
    assert ctdul.learning_rate == 1e-4 and ctdul.discovery_exploration is None
    assert ctdul.current_learning_rate == 1e-4 and ctdul.final_learning_rate is None


def test_the_mi_reward_is_not_counted_twice():
    with pytest.raises(ValueError, match="MIRewardWrapper"):
        CTDL("MlpLstmPolicy", MIRewardWrapper(spbmaze()))
    with pytest.raises(ValueError, match="MIRewardWrapper"):
        CTDUL("MlpLstmPolicy", MIRewardWrapper(spbmaze()))
    IQL("MlpLstmPolicy", MIRewardWrapper(spbmaze()))  # a plain learner may learn a shaped reward
