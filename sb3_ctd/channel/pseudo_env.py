"""The paper's pseudo-environment MI for any env whose states can be copied and stepped.

For a batch of states, every sender action is stepped from a copy of each state (with each of
the receiver's actions, uniform, and the step's chance integrated by the simulator's stratified
uniforms), and what the receiver hears next is read from its observation through the channel
protocol's token slot: ``p(token | sender action)`` as the share of those steps that end with
each token, and the MI reward I(A^1; O^2) of that table under a uniform sender action
(:func:`~sb3_ctd.channel.information.mutual_information_torch`). It is a
:class:`~sb3_ctd.channel.protocol.MISource` built from the env's ``simulator`` capability.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from sb3_ctd.channel.information import mutual_information_torch
from sb3_ctd.channel.protocol import ChannelProtocol, Simulator


class PseudoEnvMI:
    """``p(token | sender action)`` and the MI reward of a batch of states, by stepping copies.

    :param channel: the env's channel protocol (its actions and token slot); its ``simulator``
        steps the copies.
    """

    def __init__(self, channel: ChannelProtocol) -> None:
        channel.require("the pseudo-environment MI", "simulator")
        self.simulator: Simulator = channel.simulator  # type: ignore[assignment]  # required
        self.n_actions = channel.n_actions
        self.channel = channel

    def token_tables(self, states: Any) -> np.ndarray:
        """``(n, n_sender_actions, n_tokens)``, the columns in the order of the token values."""
        sim = self.simulator
        n = len(sim.observe(states, 1))
        n_sender, n_receiver = self.n_actions
        k = int(sim.chance_points)
        per_state = n_sender * n_receiver * k
        copies = sim.take(states, np.repeat(np.arange(n), per_state))
        sender = np.tile(np.repeat(np.arange(n_sender), n_receiver * k), n)
        receiver = np.tile(np.repeat(np.arange(n_receiver), k), n * n_sender)
        uniforms = np.tile((np.arange(k) + 0.5) / k, n * n_sender * n_receiver)
        after, _, _ = sim.step(copies, sender, receiver, uniforms)
        tokens = self.channel.token_ids(sim.observe(after, 1))
        n_tokens = len(self.channel.token_values)
        counts = np.eye(n_tokens)[tokens].reshape(n, n_sender, n_receiver * k, n_tokens)
        return counts.mean(axis=2)

    def mi(self, states: Any) -> np.ndarray:
        """``(n,)`` bits: I(A^1; O^2) of each state's token table under a uniform sender action."""
        tables = th.as_tensor(self.token_tables(states), dtype=th.float64)
        uniform = th.full(tables.shape[:-1], 1.0 / tables.shape[-2], dtype=th.float64)
        mi = mutual_information_torch(tables, uniform).numpy()
        return np.where(mi < 1e-12, 0.0, mi)
