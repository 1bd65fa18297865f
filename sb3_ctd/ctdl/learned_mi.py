"""A learned MI source: ``p(token heard next | both agents' observations, sender action)`` from replay.

Where the env offers no exact MI (or to do without the simulator's answers), the MI-shaping
learners estimate the channel instead: a classifier, trained on centralised inputs as CTDE
allows (both agents' current observations and the sender's action), predicts the token the
receiver hears at the next step. Its ``p(token | sender action)`` tables, one per sender action,
take the place of the pseudo-environment's, and the MI reward and loss are computed from them
exactly as from the exact ones (:func:`~sb3_ctd.channel.information.mutual_information_torch`).

A plug-in classifier over the few tokens of a cheap-talk channel, rather than a contrastive or
variational bound on I(A^1; O^2), is used because both paper terms need the whole table: the
MI reward evaluates the table under a uniform sender action and the MI loss under the sender's
current policy, differentiated through it, which a bound on one policy's MI cannot give.
Every sender action's outcome is learned from the steps on which it was taken, so the
estimate of a state is as good as the behaviour's coverage of its actions.
"""

from __future__ import annotations

import numpy as np
import torch as th
from torch import nn

from sb3_ctd.channel.information import mutual_information_torch
from sb3_ctd.channel.protocol import AGENTS, ChannelProtocol
from sb3_ctd.common.buffers import EpisodeBatch
from sb3_ctd.common.targets import masked_mean


class TokenModel(nn.Module):
    """An MLP from the joint observation ``[sender obs, receiver obs]`` to the log-probabilities
    of the token heard next, one distribution per sender action: ``(..., n_sender_actions, n_tokens)``.

    :param joint_dim: the length of the joint observation.
    :param n_sender_actions: the sender's number of actions.
    :param n_tokens: the number of values the receiver's token entry takes.
    :param hidden_dim: the width of its two hidden layers.
    """

    optimizer: th.optim.Optimizer  # set by the learner that trains it (saved with it)

    def __init__(self, joint_dim: int, n_sender_actions: int, n_tokens: int, hidden_dim: int = 64):
        super().__init__()
        self.n_sender_actions, self.n_tokens = n_sender_actions, n_tokens
        self.net = nn.Sequential(
            nn.Linear(joint_dim, hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, hidden_dim),
            nn.ReLU(),
            nn.Linear(hidden_dim, n_sender_actions * n_tokens),
        )

    def forward(self, joint_obs: th.Tensor) -> th.Tensor:
        logits = self.net(joint_obs).unflatten(-1, (self.n_sender_actions, self.n_tokens))
        return th.log_softmax(logits, dim=-1)


def joint_observations(observations: dict[str, th.Tensor]) -> th.Tensor:
    """``[sender obs, receiver obs]`` along the last dimension."""
    return th.cat([observations[AGENTS[0]], observations[AGENTS[1]]], dim=-1)


def token_model_loss(model: TokenModel, batch: EpisodeBatch, channel: ChannelProtocol) -> th.Tensor:
    """The cross-entropy of the token each stored step's sender action produced, on the steps that
    exist: ``o^2_{t+1}``'s token given ``(o^1_t, o^2_t, a^1_t)``."""
    log_probs = model(joint_observations({a: batch.observations[a][:, :-1] for a in AGENTS}))
    taken = batch.actions[..., 0, None, None].expand(*log_probs.shape[:-2], 1, log_probs.shape[-1])
    log_probs = log_probs.gather(-2, taken).squeeze(-2)  # (B, T, n_tokens)
    heard = channel.token_ids(batch.observations[AGENTS[1]][:, 1:])
    return masked_mean(-log_probs.gather(-1, heard[..., None]).squeeze(-1), batch.mask)


def learned_tables_and_mi(model: TokenModel, joint_obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """The model's ``p(token | sender action)`` tables ``(..., A, K)`` and their MI reward ``(...)``
    (bits, uniform sender action), without gradients."""
    with th.no_grad():
        tables = model(joint_obs).exp()
        uniform = th.full(tables.shape[:-1], 1.0 / tables.shape[-2], dtype=tables.dtype, device=tables.device)
        return tables, mutual_information_torch(tables, uniform).clamp_min(0.0)


def learned_tables_and_mi_numpy(
    model: TokenModel, observations: dict[str, np.ndarray], device: th.device | str = "cpu"
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`learned_tables_and_mi` of each agent's numpy observations ``(n, dim)``: float32 arrays."""
    joint = joint_observations(
        {a: th.as_tensor(obs, dtype=th.float32, device=device) for a, obs in observations.items()}
    )
    tables, mi = learned_tables_and_mi(model, joint)
    return tables.cpu().numpy().astype(np.float32), mi.cpu().numpy().astype(np.float32)
