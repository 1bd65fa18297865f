"""PBMazeConfig: the presets of the paper's table, serialisation, and validation of every field."""

from __future__ import annotations

import json

import pytest

from sb3_ctd.maze.config import Booth, PBMazeConfig
from sb3_ctd.maze.core import Maze

SPB = PBMazeConfig.spbmaze


def test_spbmaze_preset_matches_the_paper_table():
    cfg = SPB()
    assert (cfg.sender_length, cfg.receiver_length) == (8, 4)
    assert (cfg.sender_start, cfg.receiver_start) == ((4, 1), (2, 1))
    assert (cfg.correct_reward, cfg.wrong_reward, cfg.episode_limit) == (1.0, -0.5, 20)
    assert [(b.position, b.cost, b.noise) for b in cfg.booths] == [((7, 1), 0.0, 0.0)]
    assert cfg.decoys == ((0, 0), (2, 2)) and not cfg.reinit_decoys
    assert cfg.receiver_booth == (0, 1)
    assert Maze.from_config(cfg).optimal_steps_to_booth == 3
    assert cfg.booth_names == ("booth",)


@pytest.mark.parametrize("noise", [0.1, 0.3, 0.5])
def test_mpbmaze_preset_matches_the_paper_table(noise):
    cfg = PBMazeConfig.mpbmaze(noise=noise)
    assert (cfg.sender_length, cfg.receiver_length) == (5, 3)
    assert (cfg.sender_start, cfg.receiver_start) == ((3, 1), (1, 1))
    booths = {name: (b.position, b.cost, b.noise) for name, b in zip(cfg.booth_names, cfg.booths)}
    assert booths == {
        "perfect": ((1, 1), 0.0, 0.0),
        "costly": ((4, 1), 0.4, 0.0),
        "noisy": ((3, 0), 0.0, noise),
    }
    assert cfg.decoys == ()
    assert Maze.from_config(cfg).steps_to_booths() == {"perfect": 2, "costly": 1, "noisy": 1}


def test_booth_names_fall_back_to_position_in_booths():
    cfg = SPB(booths=(Booth((7, 1)), Booth((5, 0), name="alcove"), Booth((6, 1))))
    assert cfg.booth_names == ("booth0", "alcove", "booth2")


def test_presets_accept_overrides_and_revalidate():
    cfg = SPB(use_intermediate_reward=True, episode_limit=7)
    assert cfg.use_intermediate_reward and cfg.episode_limit == 7
    assert cfg.replace(episode_limit=9).episode_limit == 9
    with pytest.raises(ValueError, match="episode_limit"):
        cfg.replace(episode_limit=0)


@pytest.mark.parametrize(
    "config", [SPB(), PBMazeConfig.mpbmaze(noise=0.3), SPB(reinit_decoys=True, decoys=3)], ids=str
)
def test_to_dict_is_json_and_from_dict_inverts_it(config):
    data = json.loads(json.dumps(config.to_dict()))
    assert PBMazeConfig.from_dict(data) == config


def test_booths_given_as_dicts_become_booths():
    cfg = SPB(booths=({"position": (7, 1), "cost": 0.2},))
    assert cfg.booths == (Booth((7, 1), cost=0.2),)


BAD_CONFIGS = {
    # field named in the message: constructor of the bad config
    "booths[0].position outside": ("booths[0].position", lambda: SPB(booths=(Booth((8, 1)),))),
    "booth below the room": ("booths[0].position", lambda: SPB(booths=(Booth((3, 3)),))),
    "decoy outside": ("decoys[0]", lambda: SPB(decoys=((0, -1),))),
    "sender start outside": ("sender_start", lambda: SPB(sender_start=(8, 1))),
    "sender start in a wall": ("sender_start", lambda: SPB(sender_start=(3, 0))),
    "receiver start outside": ("receiver_start", lambda: SPB(receiver_start=(5, 1))),
    "receiver start in a wall": ("receiver_start", lambda: SPB(receiver_start=(1, 2))),
    "receiver start on the up exit": ("receiver_start", lambda: SPB(receiver_start=(4, 0))),
    "receiver start on the down exit": ("receiver_start", lambda: SPB(receiver_start=(4, 2))),
    "receiver booth on the junction": ("receiver_booth", lambda: SPB(receiver_booth=(4, 1))),
    "receiver booth outside": ("receiver_booth", lambda: SPB(receiver_booth=(0, 3))),
    "overlapping booths": ("booths", lambda: SPB(booths=(Booth((7, 1)), Booth((7, 1), cost=1.0)))),
    "no booth": ("booths", lambda: SPB(booths=())),
    "duplicate booth names": (
        "booths",
        lambda: SPB(booths=(Booth((7, 1), name="a"), Booth((6, 1), name="a"))),
    ),
    "decoy on a booth": ("decoys[1]", lambda: SPB(decoys=((0, 0), (7, 1)))),
    "two decoys on a cell": ("decoys", lambda: SPB(decoys=((0, 0), (0, 0)))),
    "decoy count without redraw": ("decoys", lambda: SPB(decoys=2)),
    "negative decoy count": ("decoys", lambda: SPB(reinit_decoys=True, decoys=-1)),
    "more decoys than free cells": ("decoys", lambda: SPB(reinit_decoys=True, decoys=23)),
    "noise above 1": ("Booth.noise", lambda: Booth((7, 1), noise=1.5)),
    "noise below 0": ("Booth.noise", lambda: Booth((7, 1), noise=-0.1)),
    "noise nan": ("Booth.noise", lambda: Booth((7, 1), noise=float("nan"))),
    "negative cost": ("Booth.cost", lambda: Booth((7, 1), cost=-0.4)),
    "unknown cost rule": ("booth_cost_per", lambda: SPB(booth_cost_per="visit")),
    "nan cost": ("Booth.cost", lambda: Booth((7, 1), cost=float("nan"))),
    "infinite cost": ("Booth.cost", lambda: Booth((7, 1), cost=float("inf"))),
    "cost not a number": ("Booth.cost", lambda: Booth((7, 1), cost="high")),
    "booth cell not ints": ("Booth.position", lambda: Booth((7.5, 1))),
    "episode_limit 0": ("episode_limit", lambda: SPB(episode_limit=0)),
    "episode_limit not an int": ("episode_limit", lambda: SPB(episode_limit=2.5)),
    "episode_limit not a number": ("episode_limit", lambda: SPB(episode_limit="20")),
    "episode_limit None": ("episode_limit", lambda: SPB(episode_limit=None)),
    "sender_length 0": ("sender_length", lambda: SPB(sender_length=0)),
    "receiver_length bool": ("receiver_length", lambda: SPB(receiver_length=True)),
    "nan reward": ("correct_reward", lambda: SPB(correct_reward=float("nan"))),
    "start not a pair": ("sender_start", lambda: SPB(sender_start=(1, 1, 1))),
}


@pytest.mark.parametrize(("field", "make"), BAD_CONFIGS.values(), ids=BAD_CONFIGS.keys())
def test_bad_config_raises_value_error_naming_the_field(field, make):
    with pytest.raises(ValueError) as err:
        make()
    assert field in str(err.value)


@pytest.mark.parametrize(
    "changes",
    [
        {"sender_start": (7, 1)},  # the start may be a booth
        {"sender_start": (0, 0)},  # or a (fixed) decoy's alcove
        {"receiver_start": (4, 1)},  # the junction is floor
        {"receiver_booth": (3, 2), "receiver_start": (3, 2)},  # an alcove booth
        {"booths": (Booth((5, 2), cost=1.0, noise=1.0),)},  # a booth in an alcove, noise 1 is legal
        {"reinit_decoys": True, "decoys": 22},  # exactly the free cells
    ],
    ids=str,
)
def test_valid_edge_configs_are_accepted(changes):
    cfg = SPB(**changes)
    for name, value in changes.items():
        assert getattr(cfg, name) == value
