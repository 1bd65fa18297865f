"""CTDL: cheap talk discovery learning = OBL + MI reward + MI loss (+ optional entropy term)."""

from __future__ import annotations

from sb3_ctd.common.mi_shaping import MIShapingAlgorithm
from sb3_ctd.obl.obl import OBL


class CTDL(MIShapingAlgorithm, OBL):
    """Cheap talk discovery learning (Lo et al. 2023, section 5.1).

    OBL (no conventions are read into messages during discovery) with the MI reward
    ``beta * I(A^1; O^2)`` (uniform p(a): it draws both agents to states where the sender's action
    can change the receiver's next observation) and the MI loss ``-kappa * I(A^1; O^2; pi_theta)`` on
    the sender (its policy-weighted MI: it makes the sender *use* the channel, spreading its mass
    evenly over the two hints, the maximum being log2(3) bits). ``alpha`` adds an entropy bonus.
    The MI reward enters OBL's fictitious rewards too.

    :param beta: MI reward factor (the paper: 2.0).
    :param kappa: MI loss factor (the paper: 1.0).
    :param alpha: entropy factor (the paper: 0.0).
    """
