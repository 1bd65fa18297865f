"""The scripted listeners of the zone experiment: the controller reaches its target, and what each
listener is told shows in its return and its live steps."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mpe2", reason="the zone env needs the mpe extra (mpe2)")

from sb3_ctd.envs.zone_channel import ACCEL, DAMPING, DT, MASS, MOVES  # noqa: E402
from sb3_ctd.experiments.zone_scripted import scripted_return, steer  # noqa: E402


def test_the_controller_brings_the_listener_to_its_target_and_holds_it_there():
    pos, vel, target = np.array([-0.9, 0.8]), np.zeros(2), np.array([0.6, -0.5])
    distances = []
    for _ in range(25):
        move = MOVES[steer(pos, vel, target)]
        pos = pos + vel * DT
        vel = vel * (1 - DAMPING) + move * ACCEL / MASS * DT
        distances.append(np.linalg.norm(pos - target))
    assert distances[0] > 1.5 and max(distances[-5:]) < 0.1


def test_being_told_the_goal_beats_the_centroid_and_a_zone_out_of_reach_is_never_heard():
    told = scripted_return("told the goal", {}, 30, 0)
    centroid = scripted_return("landmarks' centroid", {}, 30, 0)
    assert told["mean_return"] < 0 and told["mean_return"] > centroid["mean_return"] + 3 * told["sem_return"]
    out_of_reach = {"relay_landmark": None, "relay_offset": (50.0, 50.0)}
    never = scripted_return("zone, then goal", out_of_reach, 10, 0)
    assert never["channel_live_fraction"] == 0.0
    everywhere = scripted_return("zone, then goal", {"radius": 10.0}, 30, 0)
    assert everywhere["channel_live_fraction"] == 1.0
    assert everywhere["mean_return"] > centroid["mean_return"] + 3 * everywhere["sem_return"]  # it listens


def test_an_unknown_scripted_listener_is_refused():
    with pytest.raises(ValueError, match="unknown scripted listener 'oracle'"):
        scripted_return("oracle", {}, 1, 0)
