"""CTDUL's utilization stage as a part: what the learner does after the switch.

A :class:`Utilization` decides, once the switch has come, how the agents act (the behaviour's
exploitation and the actions sent to the env), what they learn from (targets, rewards, losses)
and what it keeps of the episodes (in both stages: DIAL's replay fills during discovery). A new
utilization learner is one subclass and one entry in :data:`UTILIZATIONS`, chosen by
``CTDUL(..., utilization=NAME)``.
"""

from __future__ import annotations

import io
import pathlib
from typing import TYPE_CHECKING, ClassVar

import numpy as np
import torch as th

from sb3_ctd.common.buffers import EpisodeBatch, EpisodeReplayBuffer
from sb3_ctd.common.cnet import CNetOutput
from sb3_ctd.common.exploration import greedy_actions
from sb3_ctd.common.q_learning import RecurrentQAlgorithm
from sb3_ctd.common.targets import double_q_values, lambda_returns
from sb3_ctd.dial.dial import DIALPart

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
    episodes in which the receiver heard a token) and DIAL's discretised hints."""

    message_hints = True

    def __init__(self, model: CTDUL) -> None:
        super().__init__(model)
        self.dial = DIALPart(
            model, model.buffer_size, model.batch_size, model.dru_sigma, model.message_scale, model.dial_keeps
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


#: The utilization learners of CTDUL, by the name ``CTDUL(utilization=NAME)`` takes.
UTILIZATIONS: dict[str, type[Utilization]] = {"dial": DIALUtilization, "iql": Utilization}
