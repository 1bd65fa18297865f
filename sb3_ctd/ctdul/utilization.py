"""CTDUL's utilization stage as a part: what the learner does after the switch.

A :class:`Utilization` decides, once the switch has come, how the agents act (the behaviour's
exploitation and the actions sent to the env), what they learn from (targets, rewards, losses)
and what it keeps of the episodes (in both stages: DIAL's replay fills during discovery). A new
utilization learner is one subclass and one entry in :data:`UTILIZATIONS`, chosen by
``CTDUL(..., utilization=NAME, utilization_kwargs=...)``; its own parameters are the keyword
arguments of its constructor.
"""

from __future__ import annotations

import inspect
import io
import pathlib
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch as th

from sb3_ctd.channel.protocol import AGENTS
from sb3_ctd.common.buffers import EpisodeBatch, EpisodeReplayBuffer
from sb3_ctd.common.cnet import CNetOutput
from sb3_ctd.common.exploration import greedy_actions
from sb3_ctd.common.q_learning import RecurrentQAlgorithm
from sb3_ctd.common.targets import double_q_values, lambda_returns, masked_mean
from sb3_ctd.common.validation import check_non_negative
from sb3_ctd.dial.dial import DIALPart, with_live_tokens

if TYPE_CHECKING:
    from sb3_ctd.ctdul.ctdul import CTDUL


class Utilization:
    """Independent Q-learning after the switch (the paper's CTDL + IQL ablation, ``"iql"``):
    greedy actions under the model's epsilon, Peng's Q(``iql_lambda``) double-Q targets, the
    task reward plus CTDUL's utilization bonuses (:meth:`CTDUL.utilization_bonuses`).

    :param model: the CTDUL model it is a part of.
    """

    #: whether the sender's message actions are chosen by the sign of its message (DIAL's hints)
    message_hints: ClassVar[bool] = False

    def __init__(self, model: CTDUL) -> None:
        self.model = model

    @classmethod
    def build(cls, model: CTDUL, kwargs: dict[str, Any] | None) -> Utilization:
        """The part for ``model`` with its parameters ``kwargs``, or a one-line ``ValueError``
        naming the parameters it takes."""
        kwargs = dict(kwargs or {})
        taken = [name for name in inspect.signature(cls.__init__).parameters if name not in ("self", "model")]
        unknown = sorted(set(kwargs) - set(taken))
        if unknown:
            raise ValueError(
                f"utilization_kwargs: {cls.__name__} takes {', '.join(taken) or 'no parameters'}, "
                f"not {', '.join(unknown)}"
            )
        return cls(model, **kwargs)

    def store_episode(self, episode: dict[str, np.ndarray]) -> None:
        """Take in a finished episode (in both stages)."""

    def exploit_actions(self, q_values: dict[str, th.Tensor]) -> np.ndarray:
        """What the behaviour does when it does not explore: greedy."""
        return greedy_actions(q_values)

    def env_actions(self, actions: np.ndarray, messages: dict[str, th.Tensor]) -> np.ndarray:
        """The actions sent to the envs for the chosen ones."""
        return actions

    def target_outputs(self, batch: EpisodeBatch, agent_index: int) -> th.Tensor:
        """The target network's Q-values of ``o_{t+1}`` (the base learner's)."""
        return RecurrentQAlgorithm._target_outputs(self.model, batch, agent_index)

    def td_targets(
        self, batch: EpisodeBatch, agent_index: int, q_online: th.Tensor, target_outputs: th.Tensor
    ) -> th.Tensor:
        """Peng's Q(lambda) targets on double-Q bootstraps (:func:`lambda_returns`)."""
        model = self.model
        next_value = double_q_values(q_online, target_outputs)
        rewards = model._rewards(batch, agent_index)
        return lambda_returns(rewards, batch.dones, next_value, model.gamma, model.iql_lambda)

    def rewards(self, batch: EpisodeBatch, agent_index: int | None) -> th.Tensor:
        """The training reward after the switch: the task's plus CTDUL's bonuses."""
        return batch.rewards + self.model.utilization_bonuses(batch, agent_index)

    def losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        """Each agent's TD loss."""
        return self.model._td_losses(batch, online)

    def buffers(self) -> list[EpisodeReplayBuffer]:
        """The replays this part keeps (their cached target outputs are dropped at the switch)."""
        return []

    def save(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Save what this part keeps beside the model's replay at ``path``."""

    def load(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Load what :meth:`save` wrote."""


class DIALUtilization(Utilization):
    """IQL + DIAL (the paper's, ``"dial"``): :class:`Utilization` plus DIAL's update on a replay
    of the episodes in which high MI was observed (Algorithm 1; without MI, DIAL's own rule: the
    episodes in which the receiver heard a token) and DIAL's discretised hints.

    :param model: the CTDUL model it is a part of.
    :param straight_through: DIAL's straight-through DRU (:func:`~sb3_ctd.dial.dial.dru`): the
        receiver trains on the tokens it hears at execution (``"dial_st"`` sets it).
    """

    message_hints = True

    def __init__(self, model: CTDUL, straight_through: bool = False) -> None:
        super().__init__(model)
        if not isinstance(straight_through, bool):
            raise ValueError(f"straight_through must be a bool, got {straight_through!r}")
        self.dial = DIALPart(
            model,
            model.buffer_size,
            model.batch_size,
            model.dru_sigma,
            model.message_scale,
            model.dial_keeps,
            straight_through=straight_through,
        )

    def store_episode(self, episode: dict[str, np.ndarray]) -> None:
        self.dial.store(episode)

    def env_actions(self, actions: np.ndarray, messages: dict[str, th.Tensor]) -> np.ndarray:
        return self.dial.hints(actions, messages)

    def losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        return {**super().losses(batch, online), **self.dial.losses()}

    def buffers(self) -> list[EpisodeReplayBuffer]:
        return [self.dial.replay]

    def save(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        self.dial.save(path, self.model.verbose)

    def load(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        self.dial.load(path)


class StraightThroughDIALUtilization(DIALUtilization):
    """IQL + DIAL with the straight-through DRU (``"dial_st"``; Vanneste et al. 2022, who find it
    the most consistent of DIAL's discretisations): :class:`DIALUtilization` whose receiver is fed,
    in DIAL's update, the sign of the sender's noisy message (the token it hears when it plays),
    the sender's message head trained through the sigmoid's gradient."""

    def __init__(self, model: CTDUL) -> None:
        super().__init__(model, straight_through=True)


class PositiveListeningUtilization(DIALUtilization):
    """IQL + DIAL with a positive-listening bias on the receiver (``"dial_pl"``; Eccles et al.
    2019): a loss that rewards the receiver for acting differently once it has heard a token
    than it would have had it heard nothing, so that no token is left without a meaning (a
    receiver that takes its exit after one token and waits on its booth after the other, as
    after silence, is what it pushes against).

    On each batch of the main replay the receiver's policy is the Boltzmann policy of its
    Q-values at ``temperature``; the no-message policy is that of its unroll on the same
    episodes with every heard token replaced by silence (no gradient: Eccles et al. learn an
    average policy, here it is the counterfactual one). The loss is ``-weight`` times their mean
    L1 distance over the steps after the first heard token.

    :param model: the CTDUL model it is a part of.
    :param weight: the loss's factor.
    :param temperature: the Boltzmann temperature of both policies.
    :param straight_through: DIAL's straight-through DRU (:class:`DIALUtilization`).
    """

    def __init__(
        self, model: CTDUL, weight: float = 0.1, temperature: float = 0.1, straight_through: bool = False
    ) -> None:
        super().__init__(model, straight_through=straight_through)
        check_non_negative(weight=weight)
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature!r}")
        self.weight, self.temperature = float(weight), float(temperature)

    def losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        losses = super().losses(batch, online)
        listening = positive_listening_loss(self.model, batch, online[AGENTS[1]].q_values, self.temperature)
        if listening is not None and self.weight:
            losses["positive_listening_loss"] = self.weight * listening
        return losses


def positive_listening_loss(
    model: RecurrentQAlgorithm, batch: EpisodeBatch, q_values: th.Tensor, temperature: float
) -> th.Tensor | None:
    """Minus the mean L1 distance between the receiver's Boltzmann policy on its Q-values
    ``q_values`` ``(B, T + 1, n)`` and its policy on the batch with every heard token silenced,
    over the steps after the first heard token (None where no token was heard)."""
    channel = model.channel
    receiver = batch.observations[AGENTS[1]]
    heard = channel.heard(receiver[:, 1:]) & batch.mask
    if not bool(heard.any()):
        return None
    with th.no_grad():
        silence = th.zeros_like(receiver[:, 1:, channel.token_slot])
        silenced = with_live_tokens(receiver, heard, silence, channel.token_slot)
        q_silent = model._unroll(batch, AGENTS[1], silenced).q_values
    after = (th.cumsum(th.cat([th.zeros_like(heard[:, :1]), heard], 1).int(), 1) > 0)[:, :-1] & batch.mask
    policy = th.softmax(q_values[:, :-1] / temperature, -1)
    silent_policy = th.softmax(q_silent[:, :-1] / temperature, -1)
    return -masked_mean((policy - silent_policy).abs().sum(-1), after)


class VDNDIALUtilization(DIALUtilization):
    """Value decomposition under DIAL (``"vdn_dial"``; VDN, Sunehag et al. 2018): the team's
    Q-value is the sum of the agents' and one TD error on it, with the team reward (the task's
    plus CTDUL's bonuses, the listener bonus included), trains both, on the main replay and on
    DIAL's (whose receiver is fed live messages); Peng's Q(``iql_lambda``) over the summed
    double-Q bootstraps. The receiver's value after a token then moves with the sender's, where
    under IQL each learns from its own, pessimistic, estimate.

    :param model: the CTDUL model it is a part of.
    :param straight_through: DIAL's straight-through DRU (:class:`DIALUtilization`).
    """

    def losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        return {**self.team_td_loss(batch, online), **self.dial.losses(self.team_td_loss)}

    def team_td_loss(
        self, batch: EpisodeBatch, online: dict[str, CNetOutput], buffer: EpisodeReplayBuffer | None = None
    ) -> dict[str, th.Tensor]:
        """``0.5 (sum_k Q_k(o_t, a_t) - y_t)^2`` on the steps that exist."""
        model = self.model
        buffer = model.replay_buffer if buffer is None else buffer
        q_taken, next_values = [], []
        for k, agent in enumerate(AGENTS):
            q_values = online[agent].q_values
            q_taken.append(q_values[:, :-1].gather(-1, batch.actions[..., k : k + 1]).squeeze(-1))
            target_outputs = model._cached_target_outputs(buffer, batch, k)
            next_values.append(double_q_values(q_values.detach(), target_outputs))
        with th.no_grad():
            rewards = self.rewards(batch, 1)
            next_value = next_values[0] + next_values[1]
            targets = lambda_returns(rewards, batch.dones, next_value, model.gamma, model.iql_lambda)
        return {"team_td_loss": 0.5 * masked_mean((q_taken[0] + q_taken[1] - targets) ** 2, batch.mask)}


#: The utilization learners of CTDUL, by the name ``CTDUL(utilization=NAME)`` takes.
UTILIZATIONS: dict[str, type[Utilization]] = {
    "dial": DIALUtilization,
    "dial_st": StraightThroughDIALUtilization,
    "dial_pl": PositiveListeningUtilization,
    "vdn_dial": VDNDIALUtilization,
    "iql": Utilization,
}
