"""DIAL on independent recurrent Q-learning: IQL's updates plus DIAL's over delivered episodes."""

from __future__ import annotations

from sb3_ctd.common.dial import DIALAlgorithm
from sb3_ctd.iql.iql import IQL


class DIAL(DIALAlgorithm, IQL):
    """Differentiable inter-agent learning (Foerster et al. 2016) with IQL as the base learner, as
    CTDUL uses it after discovery: every gradient update adds both agents' TD losses on a batch of
    DIAL's replay, the receiver fed the sender's DRU message after each delivered step, so that the
    receiver's TD error trains the sender's message head; at execution the sender's hint is the
    sign of its message.

    :param dial_buffer_size: capacity of DIAL's replay of delivered episodes, in transitions.
    :param dial_batch_size: episodes per DIAL update.
    :param dru_sigma: std of the DRU's training noise.
    :param message_scale: the message's scale before the DRU.
    """
