"""QMIX: recurrent per-agent Q-networks mixed monotonically by a hypernetwork of the global state."""

from __future__ import annotations

from typing import Any

import torch as th

from sb3_ctd.channel.protocol import AGENTS
from sb3_ctd.common.buffers import EpisodeBatch
from sb3_ctd.common.cnet import CNetOutput
from sb3_ctd.common.global_state import GlobalStateAlgorithm
from sb3_ctd.common.targets import masked_mean, n_step_returns
from sb3_ctd.iql.iql import IQL
from sb3_ctd.qmix.policies import QMixPolicy


class QMIX(GlobalStateAlgorithm, IQL):
    """QMIX (Rashid et al. 2018) with the recurrent C-Nets of this package.

    Each agent acts epsilon-greedily on its own recurrent Q-network (decentralised execution, as in
    IQL); training regresses the *mixed* value of the joint action taken,
    ``Q_tot(tau, a, s) = mixer(Q_sender(tau_s, a_s), Q_receiver(tau_r, a_r); s)``, on one team
    TD target. The mixer (:class:`~sb3_ctd.qmix.policies.QMixer`: hypernetworks of the global state
    ``s`` with hidden width 64 and one hyper layer, mixing embedding 32, non-negative weights through
    ``abs``, state-dependent biases) and its target copy live in the policy, so one Adam (lr 5e-4,
    the paper's), the gradient clipping, the target copies and save/load cover them. The global
    state of every step and of the state it led to is stored with the episodes
    (:class:`~sb3_ctd.common.global_state.GlobalStateAlgorithm`).

    Targets are double-Q on the mixed value: each agent's next action is the argmax of its online
    network, evaluated by its target network, and the pair is mixed by the target mixer on the next
    global state::

        y_t = r_t + gamma * mixer_target(Qhat_i(tau_{t+1}, argmax_a Q_i(tau_{t+1}, a)); s_{t+1})

    or its ``n_steps`` version.

    ``n_steps`` defaults to 20, as in IQL (:class:`~sb3_ctd.iql.IQL` says why): Monte-Carlo returns
    within the 20-step episodes, so the target networks and target mixer do not enter the default
    targets; ``n_steps=1`` gives the paper's one-step QMIX targets.

    :param learning_rate: Adam's learning rate (the paper's QMIX: 5e-4).
    :param n_steps: length of the TD targets' reward sums (20: Monte-Carlo within an episode).
    :param kwargs: see :class:`~sb3_ctd.iql.IQL` (epsilon 1.0 -> 0.1 decaying 1e-5 per step) and
        :class:`~sb3_ctd.common.base.RecurrentMultiAgentAlgorithm`. ``policy_kwargs`` may set the
        mixer's ``mixing_embed_dim`` (32) and ``hypernet_hidden_size`` (64).
    """

    policy_aliases = {"MlpLstmPolicy": QMixPolicy}
    policy: QMixPolicy

    def __init__(self, policy, env, learning_rate: float = 5e-4, n_steps: int = 20, **kwargs: Any):
        super().__init__(policy, env, learning_rate=learning_rate, n_steps=n_steps, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.policy, QMixPolicy):
            raise ValueError(f"QMIX needs a QMixPolicy (with a mixer), got {type(self.policy).__name__}")

    def _chosen_q_values(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> th.Tensor:
        """Each agent's online Q-value of the action it took, ``(B, T, n_agents)``."""
        return th.stack(
            [
                online[agent].q_values[:, :-1].gather(-1, batch.actions[..., k : k + 1]).squeeze(-1)
                for k, agent in enumerate(AGENTS)
            ],
            dim=-1,
        )

    def _mixed_targets(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> th.Tensor:
        """The team's double-Q TD targets on the mixed value, ``(B, T)`` (no gradient)."""
        with th.no_grad():
            next_q = []
            for k, agent in enumerate(AGENTS):
                target_q = self._cached_target_outputs(
                    self.replay_buffer, batch, k
                )  # Qhat(o_{t+1}), (B, T, A)
                best = online[agent].q_values[:, 1:].argmax(-1, keepdim=True)
                next_q.append(target_q.gather(-1, best).squeeze(-1))
            next_total = self.policy.mixer_target(th.stack(next_q, dim=-1), batch.extras["next_state"])
            return n_step_returns(self._rewards(batch), batch.dones, next_total, self.gamma, self.n_steps)

    def _losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        """The team TD loss ``0.5 (Q_tot(tau_t, a_t, s_t) - y_t)^2`` on the steps that exist."""
        q_total = self.policy.mixer(self._chosen_q_values(batch, online), batch.extras["state"])
        targets = self._mixed_targets(batch, online)
        return {"td_loss": 0.5 * masked_mean((q_total - targets) ** 2, batch.mask)}
