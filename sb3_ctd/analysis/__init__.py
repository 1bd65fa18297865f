"""Protocol analysis of trained pairs: interventions on the channel, signalling, causal influence,
cross-play between seeds and adaptation to a changed maze (``sb3-ctd analyze``)."""

from sb3_ctd.analysis.adaptation import Adaptation, adaptation, episodes_to_threshold
from sb3_ctd.analysis.belief_error import belief_error
from sb3_ctd.analysis.protocol import (
    PairedPolicy,
    causal_influence,
    cross_play,
    interventions,
    play,
    signalling,
)
from sb3_ctd.analysis.report import analyze, load_policy, write_report

__all__ = [
    "Adaptation",
    "PairedPolicy",
    "adaptation",
    "analyze",
    "belief_error",
    "causal_influence",
    "cross_play",
    "episodes_to_threshold",
    "interventions",
    "load_policy",
    "play",
    "signalling",
    "write_report",
]
