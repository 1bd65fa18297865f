"""CTDL's learning check (minutes): ``pytest -m slow -s tests/ctdl``.

CTDL with its defaults on MPBMaze at noise 0.5, 2 seeds x 3 000 episodes: the greedy sender ends
on the perfect booth, not on the nearer costly one it camps on first.
"""

from __future__ import annotations

import pytest
from stable_baselines3.common.callbacks import StopTrainingOnMaxEpisodes

from sb3_ctd import CTDL, evaluate
from sb3_ctd.registry import make_env

N_ENVS = 8


@pytest.mark.slow
def test_ctdl_defaults_pick_the_perfect_booth_on_mpbmaze():
    for seed in (0, 1):
        env = make_env("MPBMaze-v0", N_ENVS, seed, env_kwargs={"noise": 0.5})
        model = CTDL("MlpLstmPolicy", env, seed=seed)
        model.learn(10**8, callback=StopTrainingOnMaxEpisodes(3_000 // N_ENVS))
        final = evaluate(model, make_env("MPBMaze-v0", 4, seed + 100, env_kwargs={"noise": 0.5}), 40)
        visits = final["booth_visits"]
        print(f"\nCTDL seed {seed}: greedy steps per episode on each booth {visits}")
        assert visits["perfect"] >= 15 and visits["costly"] == 0, (seed, visits)
