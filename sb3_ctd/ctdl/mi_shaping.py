"""The paper's MI terms for any of the recurrent learners: the MI reward, the MI loss, an entropy term.

The base learner knows nothing of mutual information (beyond refusing a policy whose MI value
head no loss would train); a learner that uses it derives from
:class:`MIShapingAlgorithm` next to its own base (``CTDL(MIShapingAlgorithm, OBL)``,
``IQLMI(MIShapingAlgorithm, IQL)``), and the cooperative ``super()`` calls add the MI terms to
whatever the other base computes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv

from sb3_ctd.common.buffers import EpisodeBatch, FieldSpec
from sb3_ctd.common.cnet import CNetOutput
from sb3_ctd.common.q_learning import RecurrentQAlgorithm
from sb3_ctd.common.rollout import StepContext
from sb3_ctd.common.targets import masked_mean, n_step_returns
from sb3_ctd.common.validation import check_non_negative
from sb3_ctd.envs.wrappers import MIRewardWrapper
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import AGENTS, N_ACTIONS
from sb3_ctd.maze.mi import mutual_information_torch


class MIShapingAlgorithm(RecurrentQAlgorithm):
    """Adds the MI reward ``beta * I(A^1; O^2)`` (uniform p(a)) to every training reward, and the
    MI loss ``-kappa * I(A^1; O^2; pi_theta)`` (the sender's policy, softmax of Q over the
    temperature, differentiated through Q) with an optional entropy bonus ``alpha`` on the sender.

    The exact MI of each state acted in and its ``p(token | sender action)`` table come from the
    simulator (the env's ``info["mi"]`` and ``info["mi_table"]``) and are stored with each step.

    With ``policy_kwargs={"mi_value_head": True}`` each agent's MI value head is trained on the
    MI reward alone, towards its discounted sum to the episode's end (Monte-Carlo: the episodes
    are short, and no bootstrap needs the fictitious steps' MI heads), while the sum of both heads
    is trained as usual: the task head then holds the rest of Q.

    :param beta: weight of the MI reward.
    :param kappa: weight of the MI loss.
    :param alpha: weight of the entropy bonus on the sender's policy.
    """

    trains_mi_value_head = True

    def __init__(self, policy, env, beta: float = 2.0, kappa: float = 1.0, alpha: float = 0.0, **kwargs: Any):
        check_non_negative(beta=beta, kappa=kappa, alpha=alpha)
        self.beta, self.kappa, self.alpha = float(beta), float(kappa), float(alpha)
        super().__init__(policy, env, **kwargs)

    def _env_config(self, env: VecEnv | None = None) -> PBMazeConfig:
        """Refuses an env that already adds the MI reward: it would be counted twice."""
        config = super()._env_config(env)
        env = self.env if env is None else env
        if env is not None and any(env.env_is_wrapped(MIRewardWrapper)):
            raise ValueError(
                f"{type(self).__name__} adds the MI reward itself (beta={self.beta}): "
                "pass the env without MIRewardWrapper"
            )
        return config

    def _extra_fields(self) -> dict[str, FieldSpec]:
        return {
            **super()._extra_fields(),
            "mi": ((), np.dtype(np.float32)),
            "mi_table": ((N_ACTIONS, 3), np.dtype(np.float32)),
        }

    def _step_extras(self, context: StepContext, infos: list[dict[str, Any]]) -> dict[str, np.ndarray]:
        return {
            **super()._step_extras(context, infos),
            "mi": np.array([info["mi"] for info in infos]),
            "mi_table": np.stack([info["mi_table"] for info in infos]),
        }

    def _rewards(self, batch: EpisodeBatch, agent_index: int | None = None) -> th.Tensor:
        return super()._rewards(batch, agent_index) + self.beta * batch.extras["mi"]

    def _fictitious_rewards(self, batch: EpisodeBatch, agent: str) -> th.Tensor:
        """The MI reward of OBL's fictitious states added to their rewards (OBL-based learners)."""
        return super()._fictitious_rewards(batch, agent) + self.beta * batch.extras[f"fict_mi/{agent}"]  # type: ignore[misc]

    def _mi_losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        """The sender's MI loss and entropy bonus on the steps that exist, and each agent's MI
        value head's loss where the policy has them."""
        sender = online[AGENTS[0]]
        policy = self.policy.probabilities(sender.q_values[:, :-1])
        losses = {}
        if self.kappa:
            mi = mutual_information_torch(batch.extras["mi_table"], policy)
            losses["sender_mi_loss"] = -self.kappa * masked_mean(mi, batch.mask)
        if self.alpha:
            entropy = -(policy * th.log(policy.clamp_min(1e-12))).sum(-1)
            losses["sender_entropy_loss"] = -self.alpha * masked_mean(entropy, batch.mask)
        if self.policy.mi_value_head:
            mi_rewards = self.beta * batch.extras["mi"]
            zeros = th.zeros_like(mi_rewards)
            returns = n_step_returns(mi_rewards, batch.dones, zeros, self.gamma, mi_rewards.shape[1])
            for k, agent in enumerate(AGENTS):
                mi_q_values = online[agent].mi_q_values
                assert mi_q_values is not None  # the policy has MI heads
                taken = mi_q_values[:, :-1].gather(-1, batch.actions[..., k : k + 1]).squeeze(-1)
                losses[f"{agent}_mi_value_loss"] = 0.5 * masked_mean((taken - returns) ** 2, batch.mask)
        return losses

    def _losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        return {**super()._losses(batch, online), **self._mi_losses(batch, online)}
