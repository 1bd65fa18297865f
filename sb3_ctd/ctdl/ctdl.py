"""CTDL: cheap talk discovery learning = OBL + MI reward + MI loss (+ optional entropy term)."""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.type_aliases import Schedule

from sb3_ctd.ctdl.mi_shaping import MIShapingAlgorithm
from sb3_ctd.obl.obl import OBL


class CTDL(MIShapingAlgorithm, OBL):
    """Cheap talk discovery learning (Lo et al. 2023, section 5.1).

    OBL (no conventions are read into messages during discovery) with the MI reward
    ``beta * I(A^1; O^2)`` (uniform p(a): it draws both agents to states where the sender's action
    can change the receiver's next observation) and the MI loss ``-kappa * I(A^1; O^2; pi_theta)`` on
    the sender (its policy-weighted MI: it makes the sender *use* the channel, spreading its mass
    evenly over the two hints, the maximum being log2(3) bits). ``alpha`` adds an entropy bonus.
    The MI reward enters OBL's fictitious rewards too.

    The learning rate and the epsilon are CTDL's own defaults, not the paper's (1e-4, no epsilon):
    epsilon-uniform play on top of the Boltzmann behaviour at a higher learning rate lets the
    sender leave a booth it first camps on for one that informs more (MPBMaze), and both end
    together, epsilon at 0 and the learning rate at the paper's 1e-4, so that the greedy sender
    then holds the booth it found (docs/algorithms/ctdl.md has the measurements).

    :param beta: MI reward factor (the paper: 2.0).
    :param kappa: MI loss factor (the paper: 1.0).
    :param alpha: entropy factor (the paper: 0.0).
    :param learning_rate: Adam's learning rate while epsilon explores (the paper: 1e-4 throughout).
    :param final_learning_rate: the learning rate after ``learning_rate_steps`` (the paper's 1e-4;
        None: ``learning_rate`` throughout).
    :param learning_rate_steps: env steps after the warm-up at ``learning_rate`` (40 000: as long
        as epsilon lasts).
    :param exploration_initial_eps: epsilon-uniform play on top of OBL's Boltzmann behaviour at the
        end of the warm-up (the paper: none; 0.4 is Ape-X's base epsilon).
    :param exploration_final_eps: the floor of epsilon (0: pure Boltzmann play once it has decayed).
    :param exploration_decay: epsilon falls by this much per env step after the warm-up (0.4 -> 0
        over 40 000 steps, about 2 000 MPBMaze episodes).
    :param kwargs: OBL's and the base learner's parameters (:class:`~sb3_ctd.obl.OBL`).
    """

    def __init__(
        self,
        policy,
        env,
        learning_rate: float | Schedule = 1e-3,
        final_learning_rate: float | None = 1e-4,
        learning_rate_steps: int = 40_000,
        exploration_initial_eps: float = 0.4,
        exploration_final_eps: float = 0.0,
        exploration_decay: float = 1e-5,
        **kwargs: Any,
    ):
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            final_learning_rate=final_learning_rate,
            learning_rate_steps=learning_rate_steps,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            exploration_decay=exploration_decay,
            **kwargs,
        )
