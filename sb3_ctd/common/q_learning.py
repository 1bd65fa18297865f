"""The recurrent Q-learning base of IQL, OBL, CTDL, DIAL, CTDUL, QMIX and SI: an episode replay,
target networks and TD targets on top of the shared episode loop.

Replay ratio: ``gradient_steps`` updates are done every ``train_freq`` *finished episodes* (SB3's
names, counted in episodes over all ``n_envs`` environments stepped in lockstep), not once per env
step as in the paper.

Hooks on top of the loop's: :meth:`_target_outputs` is what the target network says of each
stored step (cached per episode until the next target copy), :meth:`_td_targets` turns it into
the TD targets (double-Q here, fictitious in OBL).
"""

from __future__ import annotations

from typing import Any

import torch as th

from sb3_ctd.channel.protocol import AGENTS
from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.common.buffers import EpisodeBatch, EpisodeReplayBuffer, observed_steps
from sb3_ctd.common.cnet import CNetOutput
from sb3_ctd.common.targets import double_q_values, masked_mean, n_step_returns
from sb3_ctd.common.validation import check_positive, episodes_of


class RecurrentQAlgorithm(RecurrentMultiAgentAlgorithm):
    """Recurrent Q-learning for the agents of a cheap-talk env, with episode replay, double-Q targets and one
    joint update of all agents.

    :param buffer_size: replay capacity in transitions (whole episodes are stored).
    :param train_freq: update every this many finished episodes (over all envs); an int, or SB3's
        ``(n, "episode")``.
    """

    replay_buffer: EpisodeReplayBuffer

    def __init__(
        self,
        policy,
        env,
        buffer_size: int = 10_000,
        train_freq: int | tuple[int, str] = 2,
        **kwargs: Any,
    ):
        check_positive(buffer_size=buffer_size)
        self.buffer_size = buffer_size
        self.train_freq = episodes_of(train_freq)
        self._episodes_since_train = 0
        super().__init__(policy, env, **kwargs)

    def _make_episode_buffer(self, obs_dims: dict[str, int]) -> EpisodeReplayBuffer:
        return EpisodeReplayBuffer(
            self.buffer_size, self.channel.episode_limit, obs_dims, self._extra_fields(), self.device
        )

    def _target_outputs(self, batch: EpisodeBatch, agent_index: int) -> th.Tensor:
        """What the target network says of each stored step, ``(B, T, ...)``: here the target
        Q-values of ``o_{t+1}``, ``(B, T, n_actions)``.

        It must depend on the stored episode and the target network only: the learner caches it
        per episode until the next target copy (:meth:`EpisodeReplayBuffer.cached`).
        """
        agent = AGENTS[agent_index]
        net = self.policy.q_net_target[agent]
        q_target = net(batch.observations[agent].transpose(0, 1), steps=observed_steps(batch).t()).q_values
        return q_target.transpose(0, 1)[:, 1:]

    def _td_targets(
        self, batch: EpisodeBatch, agent_index: int, q_online: th.Tensor, target_outputs: th.Tensor
    ) -> th.Tensor:
        """Double-Q targets ``r_t + gamma * Qhat(o_{t+1}, argmax_a Q(o_{t+1}, a))``, ``(B, T)``, or
        their ``n_steps`` version (:func:`n_step_returns`).

        The time limit counts as terminal: the limit is part of the task and the recurrent agents
        can count steps, so bootstrapping past it would value steps that cannot happen.
        """
        next_value = double_q_values(q_online, target_outputs)
        return n_step_returns(
            self._rewards(batch, agent_index), batch.dones, next_value, self.gamma, self.n_steps
        )

    def _cached_target_outputs(self, buffer: EpisodeReplayBuffer, batch: EpisodeBatch, agent_index: int):
        """:meth:`_target_outputs`, computed once per stored episode and target copy."""
        version = self._n_updates // self.target_update_interval  # target copies so far
        with th.no_grad():
            return buffer.cached(
                f"target/{AGENTS[agent_index]}",
                batch,
                version,
                lambda b: self._target_outputs(b, agent_index),
            )

    def _td_losses(
        self, batch: EpisodeBatch, online: dict[str, CNetOutput], buffer: EpisodeReplayBuffer | None = None
    ) -> dict[str, th.Tensor]:
        """Each agent's TD loss ``0.5 (Q(o_t, a_t) - y_t)^2`` on the steps that exist."""
        buffer = self.replay_buffer if buffer is None else buffer
        losses = {}
        for k, agent in enumerate(AGENTS):
            q_values = online[agent].q_values
            q_taken = q_values[:, :-1].gather(-1, batch.actions[..., k : k + 1]).squeeze(-1)
            target_outputs = self._cached_target_outputs(buffer, batch, k)
            with th.no_grad():
                targets = self._td_targets(batch, k, q_values.detach(), target_outputs)
            losses[f"{agent}_td_loss"] = 0.5 * masked_mean((q_taken - targets) ** 2, batch.mask)
        return losses

    def _losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        """Each agent's TD loss."""
        return self._td_losses(batch, online)

    def _on_episodes_finished(self, n_finished: int) -> None:
        """After ``n_finished`` episodes were stored: the updates the replay ratio asks for."""
        if self.num_timesteps < self.learning_starts or self.gradient_steps == 0:
            return
        self._episodes_since_train += n_finished
        rounds, self._episodes_since_train = divmod(self._episodes_since_train, self.train_freq)
        if rounds:
            self.train(self.gradient_steps * rounds, self.batch_size)
