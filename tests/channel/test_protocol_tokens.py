"""The channel protocol's token slot: one signed entry (PBMaze) or a one-hot of several words."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from helpers import three_word_channel


def test_a_one_hot_slot_reads_and_writes_its_words():
    channel = three_word_channel()
    obs = np.zeros((4, 6), dtype=np.float32)
    obs[:, 0], obs[:, 5] = 3.0, -2.0  # entries outside the slot
    obs[1, 1], obs[2, 2], obs[3, 3] = 1.0, 1.0, 1.0
    assert channel.heard(obs).tolist() == [False, True, True, True]
    assert channel.token_ids(obs).tolist() == [0, 1, 2, 3]
    assert channel.token_ids(th.as_tensor(obs)).tolist() == [0, 1, 2, 3]
    written = channel.with_tokens(obs[0], np.array([3, 1]))  # broadcast: one observation, two tokens
    assert written.shape == (2, 6) and written[:, 1:4].tolist() == [[0, 0, 1], [1, 0, 0]]
    assert (written[:, 0] == 3.0).all() and (written[:, 5] == -2.0).all() and obs[0, 1:4].sum() == 0


def test_the_signed_slot_of_pbmaze_reads_its_tokens_as_before():
    signed = {"message_actions": (5, 6), "token_index": 2, "token_values": (0.0, -1.0, 1.0), "token_width": 1}
    channel = three_word_channel(**signed)
    obs = np.array([[0, 0, 0.0], [0, 0, -1.0], [0, 0, 1.0]], dtype=np.float32)
    assert channel.signed and not three_word_channel().signed
    assert channel.heard(obs).tolist() == [False, True, True]
    assert channel.token_ids(obs).tolist() == [0, 1, 2]
    assert channel.token_table.tolist() == [[0.0], [-1.0], [1.0]]


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"message_actions": (0,), "token_values": ((0, 0, 0), (1, 0, 0))}, "at least two message actions"),
        ({"token_values": ((0, 0, 0), (1, 0, 0), (0, 1, 0))}, "a token for each"),
        ({"token_width": 2}, "token_width=2"),
        ({"token_values": ((1, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1))}, "silence"),
        ({"token_values": ((0, 0, 0), (0, 0, 0), (0, 1, 0), (0, 0, 1))}, "silence"),
    ],
)
def test_a_malformed_channel_is_refused_in_one_line(overrides, match):
    with pytest.raises(ValueError, match=match):
        three_word_channel(**overrides)
