"""IQL: independent recurrent Q-learning, one C-Net per agent, epsilon-greedy."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from sb3_ctd.common.exploration import greedy_actions
from sb3_ctd.common.q_learning import RecurrentQAlgorithm
from sb3_ctd.ctdl.mi_shaping import MIShapingAlgorithm


class IQL(RecurrentQAlgorithm):
    """Independent Q-learning (Tan 1993) with the recurrent C-Net and double-Q targets.

    Each agent treats the other as part of the environment. IQL + IR (the paper's intermediate
    reward baseline) is IQL on a maze with ``use_intermediate_reward=True``, e.g.
    ``gym.make("sb3_ctd/SPBMaze-v0", use_intermediate_reward=True)``; in the CLI it is ``iql_ir``.

    Its targets are ``n_steps = 20`` step returns by default: Monte-Carlo returns within PBMaze's
    20-step episodes, not the paper's one-step targets (``n_steps=1`` restores them). At this
    package's replay ratio (one update every 2 episodes, the paper's is one per env step), one-step
    targets let the max in each bootstrap inflate waiting above exiting for the receiver, which
    cannot read the goal, so that it stops leaving by an exit; Monte-Carlo targets have no
    bootstrapped max (docs/algorithms/iql.md has the measurements).

    :param exploration_initial_eps: epsilon once ``learning_starts`` steps of random play are over
        (the paper: 1.0).
    :param exploration_final_eps: the floor of epsilon (the paper: 0.1).
    :param exploration_decay: epsilon falls by this much per env step (the paper: 1e-5).
    :param n_steps: length of the TD targets' reward sums (20: Monte-Carlo within an episode).
    """

    def __init__(
        self,
        policy,
        env,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.1,
        exploration_decay: float = 1e-5,
        n_steps: int = 20,
        **kwargs: Any,
    ):
        super().__init__(
            policy,
            env,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            exploration_decay=exploration_decay,
            n_steps=n_steps,
            **kwargs,
        )

    def _exploit_actions(self, q_values: dict[str, th.Tensor]) -> np.ndarray:
        """Greedy: IQL's exploration is all in epsilon."""
        return greedy_actions(q_values)


class IQLMI(MIShapingAlgorithm, IQL):
    """IQL + MI: independent Q-learning with the MI reward and the MI loss (the paper's ablation of
    CTDL's OBL, whose conventions OBL would not form).

    :param beta: MI reward factor (the paper: 2.0).
    :param kappa: MI loss factor (the paper: 1.0).
    :param alpha: entropy factor (the paper: 0.0).
    """
