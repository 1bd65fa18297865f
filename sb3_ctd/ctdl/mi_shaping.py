"""The paper's MI terms for any of the recurrent learners: the MI reward, the MI loss, an entropy term.

The base learner knows nothing of mutual information (beyond refusing a policy whose MI value
head no loss would train); a learner that uses it derives from
:class:`MIShapingAlgorithm` next to its own base (``CTDL(MIShapingAlgorithm, OBL)``,
``IQLMI(MIShapingAlgorithm, IQL)``), and the cooperative ``super()`` calls add the MI terms to
whatever the other base computes.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import torch as th

from sb3_ctd.channel.information import mutual_information_torch
from sb3_ctd.channel.protocol import AGENTS, ChannelProtocol
from sb3_ctd.common.buffers import EpisodeBatch, FieldSpec
from sb3_ctd.common.cnet import CNetOutput
from sb3_ctd.common.q_learning import RecurrentQAlgorithm
from sb3_ctd.common.rollout import StepContext
from sb3_ctd.common.targets import masked_mean, n_step_returns
from sb3_ctd.common.validation import check_non_negative
from sb3_ctd.ctdl.learned_mi import (
    TokenModel,
    joint_observations,
    learned_tables_and_mi,
    learned_tables_and_mi_numpy,
    token_model_loss,
)

#: Where the MI terms' values come from: the env's exact MI source, or a learned model of the channel.
MI_SOURCES = ("exact", "learned")


class MIShapingAlgorithm(RecurrentQAlgorithm):
    """Adds the MI reward ``beta * I(A^1; O^2)`` (uniform p(a)) to every training reward, and the
    MI loss ``-kappa * I(A^1; O^2; pi_theta)`` (the sender's policy, softmax of Q over the
    temperature, differentiated through Q) with an optional entropy bonus ``alpha`` on the sender.

    With ``mi="exact"`` the MI of each state acted in and its ``p(token | sender action)`` table come from
    the env's MI source (the channel protocol's ``mi`` capability) and are stored with each step. With
    ``mi="learned"`` they come from a :class:`~sb3_ctd.ctdl.learned_mi.TokenModel` trained on the replay
    (both agents' observations and the sender's action -> the token heard next;
    :attr:`mi_model_gradient_steps` updates per round of the agents' updates, its own Adam): stored at rollout
    time from the model of that time (what CTDUL's rollout-time rules read), and recomputed from the
    current model for every sampled batch, so that the rewards and the MI loss of an update use the latest
    estimate; OBL's fictitious states get theirs at rollout time. The model and its optimizer are saved
    with the learner. With ``beta = kappa = 0`` the learner uses no MI at all, and needs no MI source.

    With ``policy_kwargs={"mi_value_head": True}`` each agent's MI value head is trained on the
    MI reward alone, towards its discounted sum to the episode's end (Monte-Carlo: the episodes
    are short, and no bootstrap needs the fictitious steps' MI heads), while the sum of both heads
    is trained as usual: the task head then holds the rest of Q.

    :param beta: weight of the MI reward.
    :param kappa: weight of the MI loss.
    :param alpha: weight of the entropy bonus on the sender's policy.
    :param mi: the MI source: ``"exact"`` (the env's) or ``"learned"`` (a model of the channel
        trained from the replay, for envs without one).
    """

    trains_mi_value_head = True
    #: the learned MI model's Adam learning rate, hidden width, and its updates per round of the
    #: agents' updates (every ``train_freq`` episodes), each on this many episodes of the replay
    #: (tokens are rare before discovery: the model needs many more samples than the agents' batch)
    mi_model_learning_rate: float = 1e-3
    mi_model_hidden_dim: int = 64
    mi_model_gradient_steps: int = 4
    mi_model_batch_size: int = 128

    def __init__(
        self,
        policy,
        env,
        beta: float = 2.0,
        kappa: float = 1.0,
        alpha: float = 0.0,
        mi: str = "exact",
        **kwargs: Any,
    ):
        check_non_negative(beta=beta, kappa=kappa, alpha=alpha)
        if mi not in MI_SOURCES:
            raise ValueError(f"mi must be one of {MI_SOURCES}, got {mi!r}")
        self.beta, self.kappa, self.alpha = float(beta), float(kappa), float(alpha)
        self.mi = mi
        super().__init__(policy, env, **kwargs)

    @property
    def uses_mi(self) -> bool:
        """Whether any MI term is on (``beta`` or ``kappa`` above 0)."""
        return self.beta > 0 or self.kappa > 0

    @property
    def learns_mi(self) -> bool:
        """Whether the MI terms read a learned model of the channel (``mi="learned"``)."""
        return self.uses_mi and self.mi == "learned"

    def _required_capabilities(self) -> tuple[str, ...]:
        needs_source = self.uses_mi and not self.learns_mi
        return (*super()._required_capabilities(), *(("mi",) if needs_source else ()))

    def _setup_model(self) -> None:
        super()._setup_model()
        self.mi_model: TokenModel | None = None
        if self.learns_mi:
            dims = [int(np.prod(cast(tuple[int, ...], self.observation_space[a].shape))) for a in AGENTS]
            n_tokens = len(self.channel.token_values)
            model = TokenModel(sum(dims), self.channel.n_actions[0], n_tokens, self.mi_model_hidden_dim)
            self.mi_model = model.to(self.device)
            self.mi_model.optimizer = th.optim.Adam(model.parameters(), lr=self.mi_model_learning_rate)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        names, variables = super()._get_torch_save_params()
        return ([*names, "mi_model", "mi_model.optimizer"] if self.learns_mi else names), variables

    def observed_mi(self, observations: dict[str, np.ndarray], env: Any) -> np.ndarray:
        """The MI reward of the states the envs of ``env`` are in, ``(n_envs,)`` bits: the learned
        estimate from the agents' ``observations``, or the env's exact MI."""
        if self.mi_model is not None:
            return learned_tables_and_mi_numpy(self.mi_model, observations, self.device)[1]
        assert self.channel.mi is not None  # required
        return self.channel.mi.mi(self.channel.states(env))

    def _env_channel(self, env: Any = None) -> ChannelProtocol:
        """Refuses an env that already adds the MI reward: it would be counted twice."""
        channel = super()._env_channel(env)
        env = self.env if env is None else env
        if env is not None and _adds_mi_reward(env):
            raise ValueError(
                f"{type(self).__name__} adds the MI reward itself (beta={self.beta}): "
                "pass the env without MIRewardWrapper"
            )
        return channel

    @property
    def _stores_fictitious_mi(self) -> bool:
        return self.beta > 0

    def _extra_fields(self) -> dict[str, FieldSpec]:
        fields = super()._extra_fields()
        if self.uses_mi:
            n_tokens = len(self.channel.token_values)
            fields["mi"] = ((), np.dtype(np.float32))
            fields["mi_table"] = ((self.channel.n_actions[0], n_tokens), np.dtype(np.float32))
        return fields

    def _pre_step_extras(self, context: StepContext) -> dict[str, np.ndarray]:
        extras = super()._pre_step_extras(context)
        if self.mi_model is not None:
            tables, mi = learned_tables_and_mi_numpy(self.mi_model, context.observations, self.device)
            extras.update(mi=mi, mi_table=tables)
        elif self.uses_mi:
            assert self.channel.mi is not None  # required
            states = self._env_states()
            extras.update(mi=self.channel.mi.mi(states), mi_table=self.channel.mi.token_tables(states))
        return extras

    def _states_mi(self, states: Any) -> np.ndarray:
        """The MI reward of a batch of the env's states (OBL's fictitious states): the learned
        estimate from both agents' observations of them, or the env's exact MI."""
        if self.mi_model is not None:
            belief = self.channel.belief
            assert belief is not None  # OBL's
            observed = {agent: belief.observe(states, k) for k, agent in enumerate(AGENTS)}
            return learned_tables_and_mi_numpy(self.mi_model, observed, self.device)[1]
        assert self.channel.mi is not None  # required
        return self.channel.mi.mi(states)

    def train(self, gradient_steps: int, batch_size: int) -> None:
        """With a learned MI source, :attr:`mi_model_gradient_steps` updates of its model on
        episodes of the replay first (as many whatever the agents' ``gradient_steps``: its data
        come by the episode), then the agents' updates."""
        model = self.mi_model
        if model is not None:
            for _ in range(self.mi_model_gradient_steps):
                sample = self._episode_buffer.sample(self.mi_model_batch_size, self._rng)
                loss = token_model_loss(model, sample, self.channel)
                model.optimizer.zero_grad()
                loss.backward()
                model.optimizer.step()
                self.logger.record_mean("train/mi_model_loss", loss.item())
        super().train(gradient_steps, batch_size)

    def _prepare_batch(self, batch: EpisodeBatch) -> EpisodeBatch:
        """With a learned MI source: the batch's MI rewards and tables recomputed from its model."""
        batch = super()._prepare_batch(batch)
        if self.mi_model is None:
            return batch
        tables, mi = learned_tables_and_mi(self.mi_model, joint_observations(batch.observations)[:, :-1])
        return batch._replace(extras={**batch.extras, "mi": mi * batch.mask, "mi_table": tables})

    def _rewards(self, batch: EpisodeBatch, agent_index: int | None = None) -> th.Tensor:
        rewards = super()._rewards(batch, agent_index)
        return rewards + self.beta * batch.extras["mi"] if self.beta else rewards

    def _fictitious_rewards(self, batch: EpisodeBatch, agent: str) -> th.Tensor:
        """The MI reward of OBL's fictitious states added to their rewards (OBL-based learners)."""
        rewards = super()._fictitious_rewards(batch, agent)  # type: ignore[misc]
        return rewards + self.beta * batch.extras[f"fict_mi/{agent}"] if self.beta else rewards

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
        if self.policy.mi_value_head and self.beta:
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


def _adds_mi_reward(env: Any) -> bool:
    """Whether an env of the VecEnv is wrapped in :class:`~sb3_ctd.envs.wrappers.MIRewardWrapper`."""
    try:
        return any(env.get_attr("adds_mi_reward"))
    except AttributeError:
        return False
