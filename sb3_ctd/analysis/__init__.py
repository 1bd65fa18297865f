"""Protocol analysis of trained pairs: interventions on the channel, signalling, causal influence,
cross-play between seeds, adaptation to a changed maze, and learned components (MI source,
belief) against PBMaze's exact ones (``sb3-ctd analyze``)."""

from sb3_ctd.analysis.adaptation import Adaptation, adaptation, episodes_to_threshold
from sb3_ctd.analysis.belief_error import belief_error
from sb3_ctd.analysis.mi_error import draw_mi_error, mi_error
from sb3_ctd.analysis.protocol import (
    PairedPolicy,
    causal_influence,
    code_carrier,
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
    "code_carrier",
    "cross_play",
    "draw_mi_error",
    "episodes_to_threshold",
    "interventions",
    "load_policy",
    "mi_error",
    "play",
    "signalling",
    "write_report",
]
