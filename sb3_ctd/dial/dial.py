"""DIAL (Foerster et al. 2016) over a cheap-talk channel, as a part any recurrent learner can take on.

The channel only carries a message on some steps (on PBMaze: where the sender hints from a
functional booth while the receiver stands on its own), so, as in the paper, DIAL keeps a second
replay of the episodes in which the channel was used (:meth:`DIALAlgorithm._dial_keeps`: here,
those in which the receiver heard a token). Its update unrolls the sender first, then the
receiver on the stored observations with the token of each step it heard one replaced by the
sender's live message through the DRU, ``2 * sigmoid(scale * m + N(0, sigma)) - 1`` (in (-1, 1),
the token's range): the receiver's TD error then trains the sender's message head through that
input, and only through those steps. At execution the message is discretised: where the
sender's Q-head picks a message action, the one sent is the second (token +1) if ``m > 0``, else
the first (token -1). A channel of more than two tokens (one entry per message action) has a
message of as many entries, fed as the tokens weighted by ``softmax(scale * m + noise)`` and
discretised to the largest entry's message action.
"""

from __future__ import annotations

import io
import pathlib
from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.save_util import save_to_pkl

from sb3_ctd.channel.protocol import AGENTS, ChannelProtocol
from sb3_ctd.common.buffers import EpisodeBatch, EpisodeReplayBuffer
from sb3_ctd.common.cnet import CNetOutput, hints_from_messages
from sb3_ctd.common.q_learning import RecurrentQAlgorithm
from sb3_ctd.common.validation import check_non_negative
from sb3_ctd.iql.iql import IQL

#: TD losses of a batch given its online unrolls and the replay it came from (for cached targets).
TDLosses = Callable[[EpisodeBatch, dict[str, CNetOutput], EpisodeReplayBuffer], dict[str, th.Tensor]]


def dru(
    messages: th.Tensor,
    sigma: float,
    scale: float = 1.0,
    training: bool = True,
    straight_through: bool = False,
) -> th.Tensor:
    """DIAL's discretise/regularise unit mapped to the token's range: ``2 sigmoid(scale m + noise) - 1``
    with Gaussian noise of std ``sigma`` in training, the sign of ``m`` (+-1) at execution.

    ``straight_through`` (the ST-DRU of Vanneste et al. 2022): in training too the receiver is fed
    the sign of the noisy message, the token it would hear at execution, and the gradient is the
    sigmoid's, so that the receiver learns on the inputs it meets when it plays."""
    if not training:
        return th.where(messages > 0, 1.0, -1.0).to(messages.dtype)
    noise = th.randn_like(messages) * sigma if sigma else 0.0
    soft = 2.0 * th.sigmoid(scale * messages + noise) - 1.0
    if not straight_through:
        return soft
    hard = th.where(soft > 0, 1.0, -1.0).to(soft.dtype)
    return soft + (hard - soft).detach()


def categorical_dru(
    messages: th.Tensor, sigma: float, scale: float = 1.0, straight_through: bool = False
) -> th.Tensor:
    """:func:`dru` for a message of one entry per message action ``(..., k)``, in training:
    ``softmax(scale m + noise)``, the weights of the tokens the receiver is fed; with
    ``straight_through``, the one-hot of the largest, with the softmax's gradient."""
    noise = th.randn_like(messages) * sigma if sigma else 0.0
    weights = th.softmax(scale * messages + noise, dim=-1)
    if not straight_through:
        return weights
    hard = th.nn.functional.one_hot(weights.argmax(-1), weights.shape[-1]).to(weights.dtype)
    return weights + (hard - weights).detach()


def live_tokens(
    messages: th.Tensor, channel: ChannelProtocol, sigma: float, scale: float, straight_through: bool = False
) -> th.Tensor:
    """What DIAL's update feeds the receiver in the token slot for the sender's messages, ``(B, T,
    token_width)``: the DRU of a real-valued message (two tokens, -1 and +1), or the token
    vectors weighted by :func:`categorical_dru` (one message entry per message action)."""
    if channel.signed:
        return dru(messages, sigma, scale, straight_through=straight_through).unsqueeze(-1)
    table = th.as_tensor(channel.token_table[1:], dtype=messages.dtype, device=messages.device)
    return categorical_dru(messages, sigma, scale, straight_through) @ table


def with_live_tokens(receiver_obs: th.Tensor, heard: th.Tensor, tokens: th.Tensor, slot: slice) -> th.Tensor:
    """The receiver's observations ``(B, T + 1, d)`` whose token slot (entries ``slot``) at step
    t + 1 is ``tokens[:, t]`` ``(B, T, width)`` wherever ``heard[:, t]``, differentiably; other
    entries unchanged."""
    stored = receiver_obs[:, 1:, slot]
    live = th.where(heard.unsqueeze(-1), tokens, stored)
    values = th.cat([receiver_obs[:, :1, slot], live], dim=1)
    return th.cat([receiver_obs[..., : slot.start], values, receiver_obs[..., slot.stop :]], dim=-1)


class DIALPart:
    """DIAL's replay, update and discretised hints, as a part a recurrent Q-learner holds.

    :param model: the learner (its channel, unrolls, TD losses and generator are used).
    :param buffer_size: capacity of DIAL's replay in transitions (whole episodes).
    :param batch_size: episodes per DIAL update (one with every gradient update).
    :param dru_sigma: std of the DRU's training noise.
    :param message_scale: the message's scale before the DRU.
    :param keeps: which finished episodes DIAL's replay stores.
    :param straight_through: the straight-through DRU (:func:`dru`).
    """

    def __init__(
        self,
        model: RecurrentQAlgorithm,
        buffer_size: int,
        batch_size: int,
        dru_sigma: float,
        message_scale: float,
        keeps: Callable[[dict[str, np.ndarray]], bool],
        straight_through: bool = False,
    ) -> None:
        self.model = model
        self.straight_through = bool(straight_through)
        self.batch_size = batch_size
        self.dru_sigma = dru_sigma
        self.message_scale = message_scale
        self.keeps = keeps
        main = model.replay_buffer
        self.replay = EpisodeReplayBuffer(
            buffer_size,
            main.max_length,
            {a: main.fields[f"obs/{a}"][0][0] for a in AGENTS},
            {name: main.fields[name] for name in main.extra_names},
            model.device,
        )

    def store(self, episode: dict[str, np.ndarray]) -> None:
        """Keep ``episode`` in DIAL's replay if :attr:`keeps` says so."""
        if self.keeps(episode):
            self.replay.add(episode)

    def hints(self, actions: np.ndarray, messages: dict[str, th.Tensor]) -> np.ndarray:
        """The joint actions with the sender's message action chosen by the sign of its message."""
        actions = actions.copy()
        actions[:, 0] = hints_from_messages(
            actions[:, 0], messages[AGENTS[0]].cpu().numpy(), self.model.channel.message_actions
        )
        return actions

    def unroll(self, batch: EpisodeBatch) -> dict[str, CNetOutput]:
        """The sender's unroll, then the receiver's with the sender's DRU messages as its tokens
        after every step it heard one."""
        model, channel = self.model, self.model.channel
        sender = model._unroll(batch, AGENTS[0])
        tokens = live_tokens(
            sender.message[:, :-1], channel, self.dru_sigma, self.message_scale, self.straight_through
        )
        receiver = batch.observations[AGENTS[1]]
        heard = channel.heard(receiver[:, 1:]) & batch.mask
        observations = with_live_tokens(receiver, heard, tokens, channel.token_slot)
        return {AGENTS[0]: sender, AGENTS[1]: model._unroll(batch, AGENTS[1], observations)}

    def losses(self, td_losses: TDLosses | None = None) -> dict[str, th.Tensor]:
        """The TD losses (``td_losses``, by default the learner's per-agent ones) on a batch of
        DIAL's replay, the receiver fed live messages."""
        if len(self.replay) == 0:
            return {}
        batch = self.replay.sample(self.batch_size, self.model._rng)
        td_losses = self.model._td_losses if td_losses is None else td_losses
        losses = td_losses(batch, self.unroll(batch), self.replay)
        return {f"dial_{name}": loss for name, loss in losses.items()}

    def save(self, path: str | pathlib.Path | io.BufferedIOBase, verbose: int = 0) -> None:
        """DIAL's replay beside the main one (``replay.pkl`` -> ``replay.dial.pkl``)."""
        save_to_pkl(_dial_path(path), self.replay, verbose)

    def load(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        self.replay = self.model._read_replay(_dial_path(path))


def heard_a_token(model: RecurrentQAlgorithm) -> Callable[[dict[str, np.ndarray]], bool]:
    """DIAL's own rule for its replay: the episodes in which the receiver heard a token."""
    return lambda episode: bool(model.channel.heard(episode[f"obs/{AGENTS[1]}"][1:]).any())


class DIALAlgorithm(RecurrentQAlgorithm):
    """Adds DIAL (a :class:`DIALPart`: its replay of the episodes in which the receiver heard a
    token, its update and its discretised hints) to a recurrent Q-learner.

    :param dial_buffer_size: capacity of DIAL's replay in transitions.
    :param dial_batch_size: episodes per DIAL update (one with every gradient update).
    :param dru_sigma: std of the DRU's training noise (the paper does not give it).
    :param message_scale: the message is multiplied by this before the DRU (a larger scale lets a
        small message move the receiver's input further, so a goal-dependent message forms from
        messages near 0).
    """

    def __init__(
        self,
        policy,
        env,
        dial_buffer_size: int = 10_000,
        dial_batch_size: int = 32,
        dru_sigma: float = 0.5,
        message_scale: float = 5.0,
        **kwargs: Any,
    ):
        check_dial_arguments(dial_buffer_size, dial_batch_size, dru_sigma, message_scale)
        self.dial_buffer_size = dial_buffer_size
        self.dial_batch_size = dial_batch_size
        self.dru_sigma = float(dru_sigma)
        self.message_scale = float(message_scale)
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        self.dial_part = DIALPart(
            self,
            self.dial_buffer_size,
            self.dial_batch_size,
            self.dru_sigma,
            self.message_scale,
            heard_a_token(self),
        )
        self.policy.message_hints = True

    @property
    def dial_replay_buffer(self) -> EpisodeReplayBuffer:
        """DIAL's replay."""
        return self.dial_part.replay

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "dial_part"]

    def _store_episode(self, episode: dict[str, np.ndarray]) -> None:
        super()._store_episode(episode)
        self.dial_part.store(episode)

    def _env_actions(self, actions: np.ndarray, messages: dict[str, th.Tensor]) -> np.ndarray:
        return self.dial_part.hints(super()._env_actions(actions, messages), messages)

    def _losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        return {**super()._losses(batch, online), **self.dial_part.losses()}

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Both replays, DIAL's beside the main one (``replay.pkl`` -> ``replay.dial.pkl``)."""
        super().save_replay_buffer(path)
        self.dial_part.save(path, self.verbose)

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        super().load_replay_buffer(path)
        self.dial_part.load(path)

    def set_parameters(self, load_path_or_dict, exact_match: bool = True, device="auto") -> None:
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)
        self.dial_part.replay.clear_cache()


def check_dial_arguments(buffer_size: int, batch_size: int, dru_sigma: float, message_scale: float) -> None:
    """Refuse DIAL settings out of range, in one line."""
    if buffer_size <= 0 or batch_size <= 0:
        raise ValueError(
            f"dial_buffer_size and dial_batch_size must be > 0, got {buffer_size}, {batch_size}"
        )
    check_non_negative(dru_sigma=dru_sigma, message_scale=message_scale)


def _dial_path(path: str | pathlib.Path | io.BufferedIOBase) -> pathlib.Path:
    if not isinstance(path, str | pathlib.Path):
        raise ValueError("DIAL's replays are saved beside each other: give a file path")
    path = pathlib.Path(path)
    return path.with_name(f"{path.stem}.dial{path.suffix or '.pkl'}")


class DIAL(DIALAlgorithm, IQL):
    """Differentiable inter-agent learning (Foerster et al. 2016) with IQL as the base learner, as
    CTDUL uses it after discovery: every gradient update adds both agents' TD losses on a batch of
    DIAL's replay, the receiver fed the sender's DRU message after each delivered step, so that the
    receiver's TD error trains the sender's message head; at execution the sender's hint is the
    sign of its message.

    :param dial_buffer_size: capacity of DIAL's replay of delivered episodes, in transitions.
    :param dial_batch_size: episodes per DIAL update.
    :param dru_sigma: std of the DRU's training noise.
    :param message_scale: the message's scale before the DRU.
    """
