"""The layout family: a deterministic generator whose every layout is valid and solvable, and a
development / test split that do not share a layout."""

from __future__ import annotations

import numpy as np
import pytest

from sb3_ctd.envs import PBMazeConfig, layout_names, layouts, random_layout
from sb3_ctd.maze import layouts as family
from sb3_ctd.maze.config import Booth
from sb3_ctd.maze.mi import mi_heatmap


def test_the_family_is_the_same_on_every_call_and_its_splits_share_nothing():
    dev, test, fresh = layouts("dev"), layouts("test"), layouts("fresh")
    assert dev == layouts("dev") and test == layouts("test") and fresh == layouts("fresh")
    assert len(dev) >= 8 and len(test) >= 8 and len(fresh) == 8
    assert not set(layout_names("dev")) & set(layout_names("test"))
    assert not set(layout_names("fresh")) & (set(layout_names("dev")) | set(layout_names("test")))
    assert not [c for c in test + fresh if c in dev] and not [c for c in fresh if c in test]
    every = dev + test + fresh
    assert len({c.to_dict().__repr__() for c in every}) == len(every)  # no layout twice
    assert layout_names("dev")[:2] == ["mirrored", "far-booth"]
    assert layouts("dev", 3) == dev[:3]


@pytest.mark.parametrize("split", family.SPLITS)
def test_every_layout_is_valid_solvable_and_its_free_booth_carries_the_most_mi(split):
    for config in layouts(split):
        assert PBMazeConfig.from_dict(config.to_dict()) == config  # the config's validation accepts it
        facts = family.check_layout(config)
        assert 0 < facts.fastest <= config.episode_limit
        assert family.LENGTHS[0] <= config.sender_length <= 8 and 3 <= config.receiver_length <= 8
        assert 1 <= len(config.booths) <= 3 and config.n_decoys <= 3
        heat = mi_heatmap(config)
        x, y = config.booths[0].position
        assert config.booths[0].noise == 0 and config.booths[0].cost == 0
        assert heat[y, x] == pytest.approx(np.nanmax(heat))


def test_the_generator_varies_what_the_table_lets_vary():
    configs = [random_layout(seed) for seed in range(40)]
    assert configs[0] == random_layout(0) and configs[0] != configs[1]
    assert len({c.sender_length for c in configs}) >= 5 and len({c.receiver_length for c in configs}) >= 5
    assert {len(c.booths) for c in configs} == {1, 2, 3}
    assert {c.n_decoys for c in configs} == {0, 1, 2, 3}
    booths = [b for c in configs for b in c.booths]
    assert any(b.noise > 0 for b in booths) and any(b.cost > 0 for b in booths)
    assert any(b.position[1] != 1 for b in booths) and any(b.position[1] == 1 for b in booths)  # alcoves too


def test_a_layout_that_cannot_be_solved_in_time_or_lacks_a_free_booth_is_refused():
    with pytest.raises(ValueError, match="episode limit 10"):
        family.check_layout(family.far_booth().replace(episode_limit=10))  # 13 steps are needed
    noisy_only = PBMazeConfig.spbmaze(booths=(Booth((7, 1), noise=0.5, name="noisy"),))
    with pytest.raises(ValueError, match="noiseless free booth"):
        family.check_layout(noisy_only)
    with pytest.raises(ValueError, match="no layout passed"):
        family.random_layout(0, episode_limit=2)  # nothing is solvable in 2 steps


def test_the_far_booth_and_the_mirrored_room_are_what_they_say():
    far = family.layout_facts(family.far_booth())
    assert far.sender_steps == {"booth": 6} and far.receiver_steps == 3
    mirrored = family.layout_facts(family.mirrored_room())
    assert mirrored.sender_steps == {"booth": 3} and family.mirrored_room().booths[0].position == (0, 1)


def test_steps_between_walks_a_next_table():
    chain = np.array([[1, 0], [2, 0], [2, 1]])  # 0 -> 1 -> 2
    assert family.steps_between(chain, 0, [2]) == 2 and family.steps_between(chain, 0, [0]) == 0
    assert family.steps_between(np.array([[0], [1]]), 0, [1]) == -1


def test_a_bad_split_or_count_is_a_clear_error():
    with pytest.raises(ValueError, match="split must be one of dev, test"):
        layouts("train")
    with pytest.raises(ValueError, match=r"n must be in \[1, 8\]"):
        layouts("test", 9)
