"""What a cheap-talk env and the learners share: the channel protocol (the one interface between
them), the mutual information of token tables and the draws both sides make."""

from sb3_ctd.channel.information import mutual_information_torch
from sb3_ctd.channel.protocol import (
    AGENTS,
    BeliefTracker,
    ChannelProtocol,
    ExactBelief,
    GlobalState,
    ListenerKey,
    MISource,
    channel_of,
)

__all__ = [
    "AGENTS",
    "BeliefTracker",
    "ChannelProtocol",
    "ExactBelief",
    "GlobalState",
    "ListenerKey",
    "MISource",
    "channel_of",
    "mutual_information_torch",
]
