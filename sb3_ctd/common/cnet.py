"""The C-Net: one agent's recurrent dueling Q-network (R2D2 body) with a DIAL message head, and
the small functions on its outputs and recurrent states that the learners share."""

from __future__ import annotations

from typing import NamedTuple, cast

import numpy as np
import torch as th
import torch.nn.functional as F
from torch import nn


def hints_from_messages(
    sender_actions: np.ndarray, messages: np.ndarray, message_actions: tuple[int, ...]
) -> np.ndarray:
    """DIAL's discretised message at execution: where the sender's Q-head picks one of its
    ``message_actions``, the one sent is the message's: with two message actions and a
    real-valued message ``(n,)``, the second (token +1) if it is > 0, else the first (token -1);
    with a message of one entry per message action ``(n, k)``, that of its largest entry. Other
    actions stay."""
    sender_actions, messages = np.asarray(sender_actions), np.asarray(messages)
    if messages.ndim > sender_actions.ndim:
        hint = np.asarray(message_actions)[messages.argmax(-1)]
    else:
        hint = np.where(messages > 0, message_actions[1], message_actions[0])
    return np.where(np.isin(sender_actions, message_actions), hint, sender_actions)


class LSTMStates(NamedTuple):
    """Recurrent state of both agents: ``h`` and ``c`` of shape ``(2 agents, n_envs, hidden)``."""

    h: th.Tensor
    c: th.Tensor


class CNetOutput(NamedTuple):
    q_values: th.Tensor  # (T, B, n_actions)
    message: th.Tensor  # (T, B), or (T, B, k) with k message entries: the real-valued DIAL message
    state: tuple[th.Tensor, th.Tensor]  # LSTM (h, c), each (1, B, hidden)
    features: th.Tensor  # (T, B, lstm_hidden): LSTM outputs, for heads that subclasses add
    mi_q_values: th.Tensor | None = None  # (T, B, n_actions): the MI value head's part, if any


class CNet(nn.Module):
    """LSTM on the flat observation, then a two-layer MLP with dueling value/advantage heads
    (Q-values) and a message head (used by DIAL) of ``message_dim`` units: one real-valued message
    for a channel of two tokens, one entry per message action otherwise.

    With ``mi_head`` a second dueling head estimates the part of Q that is the MI reward; the
    Q-values are the sum of both heads while ``include_mi`` is set, the task head's alone when
    it is not (a learner drops the MI part at once by unsetting it).

    Sequences are time-major, ``(T, B, obs_dim)``, so that one ATen LSTM call unrolls a whole
    batch of episodes.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        lstm_hidden_size: int = 128,
        hidden_size: int = 128,
        mi_head: bool = False,
        message_dim: int = 1,
    ):
        super().__init__()
        self.message_dim = int(message_dim)
        self.lstm = nn.LSTM(obs_dim, lstm_hidden_size)
        self.trunk = nn.Sequential(
            nn.Linear(lstm_hidden_size, hidden_size),
            nn.ReLU(),
            nn.Linear(hidden_size, hidden_size),
            nn.ReLU(),
        )
        self.value = nn.Linear(hidden_size, 1)
        self.advantage = nn.Linear(hidden_size, n_actions)
        self.message = nn.Linear(hidden_size, self.message_dim)
        self.mi_head = bool(mi_head)
        self.include_mi = self.mi_head
        if self.mi_head:
            self.mi_value = nn.Linear(hidden_size, 1)
            self.mi_advantage = nn.Linear(hidden_size, n_actions)
        for name, param in self.named_parameters():
            if "weight" in name:
                nn.init.xavier_uniform_(param)
            else:
                nn.init.zeros_(param)

    def forward(
        self,
        obs: th.Tensor,
        state: tuple[th.Tensor, th.Tensor] | None = None,
        steps: th.Tensor | None = None,
    ) -> CNetOutput:
        """The unroll of ``obs`` ``(T, B, d)`` from ``state`` (None: zeros).

        ``steps`` (bool, ``(T, B)``) marks the steps whose Q-values and messages are needed (those of
        each episode, not the padding after it): the heads run on those rows only and the others'
        outputs are 0. The LSTM still runs over every step (one call over the padded batch is
        cheaper on the CPU than any split of it), and ``features`` holds all of them.
        """
        features, new_state = self.lstm(obs, state)
        if steps is None:
            return self._heads(features, new_state)
        rows = steps.reshape(-1).nonzero().squeeze(-1)
        flat = features.reshape(-1, features.shape[-1])
        if len(rows) == len(flat):
            return self._heads(features, new_state)
        out = self._heads(flat.index_select(0, rows), new_state)
        q_values = flat.new_zeros(len(flat), out.q_values.shape[-1]).index_copy(0, rows, out.q_values)
        message = flat.new_zeros(len(flat), *out.message.shape[1:]).index_copy(0, rows, out.message)
        mi_q_values = None
        if out.mi_q_values is not None:
            mi_q_values = th.zeros_like(q_values).index_copy(0, rows, out.mi_q_values).view(*steps.shape, -1)
        return CNetOutput(
            q_values.view(*steps.shape, -1),
            message.view(*steps.shape, *out.message.shape[1:]),
            new_state,
            features,
            mi_q_values,
        )

    def step(self, obs: th.Tensor, state: tuple[th.Tensor, th.Tensor]) -> CNetOutput:
        """One time step, ``obs`` ``(B, d)`` and ``state`` each ``(B, hidden)``; outputs without the
        time axis. Same maths as :meth:`forward` with ``T = 1``, through the LSTM cell kernel, which
        costs a third of a one-step ``nn.LSTM`` call on the CPU (the rollout takes one per step)."""
        h, c = self.cell(obs, state)
        return self._heads(h, (h, c))

    def cell(self, obs: th.Tensor, state: tuple[th.Tensor, th.Tensor]) -> tuple[th.Tensor, th.Tensor]:
        """The LSTM's ``(h, c)`` after one step of ``obs`` ``(B, d)`` from ``state``."""
        lstm = self.lstm
        # nn.Module's __getattr__ is typed Tensor | Module; these are the LSTM's parameters
        w_ih, w_hh = cast(th.Tensor, lstm.weight_ih_l0), cast(th.Tensor, lstm.weight_hh_l0)
        b_ih, b_hh = cast(th.Tensor, lstm.bias_ih_l0), cast(th.Tensor, lstm.bias_hh_l0)
        return th.lstm_cell(obs, state, w_ih, w_hh, b_ih, b_hh)

    def _heads(self, features: th.Tensor, state: tuple[th.Tensor, th.Tensor]) -> CNetOutput:
        # the layers' functions called directly: the same maths as calling the modules, without
        # their per-call overhead (a tenth of a rollout step's network time)
        first, second = cast(nn.Linear, self.trunk[0]), cast(nn.Linear, self.trunk[2])
        hidden = F.relu(
            F.linear(F.relu(F.linear(features, first.weight, first.bias)), second.weight, second.bias)
        )
        advantage = F.linear(hidden, self.advantage.weight, self.advantage.bias)
        value = F.linear(hidden, self.value.weight, self.value.bias)
        q_values = value + advantage - advantage.mean(dim=-1, keepdim=True)
        message = F.linear(hidden, self.message.weight, self.message.bias)
        message = message.squeeze(-1) if self.message_dim == 1 else message
        mi_q_values = None
        if self.mi_head:
            mi_advantage = F.linear(hidden, self.mi_advantage.weight, self.mi_advantage.bias)
            mi_value = F.linear(hidden, self.mi_value.weight, self.mi_value.bias)
            mi_q_values = mi_value + mi_advantage - mi_advantage.mean(dim=-1, keepdim=True)
            if self.include_mi:
                q_values = q_values + mi_q_values
        return CNetOutput(q_values, message, state, features, mi_q_values)

    def states_along(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """LSTM ``(h, c)`` after each step of ``obs`` ``(T, B, d)``, each ``(T, B, hidden)``, from a zero
        state: the points from which OBL's fictitious continuations branch off (``nn.LSTM`` returns
        only the last cell state, so this steps the cell through time)."""
        zeros = obs.new_zeros(obs.shape[1], self.lstm.hidden_size)
        state, hs, cs = (zeros, zeros), [], []
        for t in range(obs.shape[0]):
            state = self.cell(obs[t], state)
            hs.append(state[0])
            cs.append(state[1])
        return th.stack(hs), th.stack(cs)


def reset_states(state: LSTMStates, episode_start: np.ndarray) -> LSTMStates:
    """Zero the recurrent state of the envs whose episode starts now."""
    if not np.any(episode_start):
        return state
    keep = th.as_tensor(~np.asarray(episode_start, dtype=bool), dtype=state.h.dtype, device=state.h.device)
    keep = keep.view(1, -1, 1)
    return LSTMStates(state.h * keep, state.c * keep)


def batch_first(output: CNetOutput) -> CNetOutput:
    """A time-major C-Net unroll as ``(B, T, ...)`` (the replay's layout)."""
    return CNetOutput(
        output.q_values.transpose(0, 1),
        output.message.transpose(0, 1),
        output.state,
        output.features.transpose(0, 1),
        None if output.mi_q_values is None else output.mi_q_values.transpose(0, 1),
    )
