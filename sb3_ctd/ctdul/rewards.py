"""CTDUL's rewards after the switch: the one-shot MI bonus and the listener bonus (pure functions)."""

from __future__ import annotations

import torch as th


def first_steps(flags: th.Tensor) -> th.Tensor:
    """``(B, T)`` float: 1 on the first flagged step of each episode, 0 elsewhere."""
    flags = flags.to(th.float32)
    return flags * (th.cumsum(flags, dim=1) == 1)


def one_shot_bonuses(first: th.Tensor, bonus: float, episode_limit: int, origin: int = 0) -> th.Tensor:
    """``(B, T)`` float: ``bonus`` on each episode's step flagged in ``first`` (its first step of
    high MI, :func:`first_steps`), shrunk linearly with that step from ``origin`` (the full bonus
    there and before) to 0 at ``episode_limit``: reaching the channel is worth the time left to
    use it, so the agents are paid to reach it early rather than merely to reach it, and, paid
    once, not for camping there.
    """
    steps = th.arange(first.shape[1], device=first.device, dtype=first.dtype)
    left = 1.0 - (steps - origin).clamp_min(0.0) / max(episode_limit - origin, 1)
    return bonus * first * left


def listener_keys(token_ids: th.Tensor, cells: th.Tensor, n_messages: int) -> th.Tensor:
    """``(..., T)`` long: for each step ``t``, the pair (the last token the receiver has been
    shown up to ``o_{t+1}``, its key in ``o_{t+1}``) as ``n_messages * key + token - 1``; -1 on
    the steps before any token was heard.

    :param token_ids: ``(..., T + 1)`` the tokens of the receiver's observations (the channel
        protocol's :meth:`~sb3_ctd.channel.protocol.ChannelProtocol.token_ids`: 0 for silence).
    :param cells: ``(..., T + 1)`` their keys (the channel protocol's ``listener_key``: on PBMaze
        the receiver's cell).
    :param n_messages: the number of tokens other than silence.
    """
    steps = th.arange(token_ids.shape[-1], device=token_ids.device).expand_as(token_ids)
    last = th.cummax(th.where(token_ids != 0, steps, 0), dim=-1).values
    heard = token_ids.gather(-1, last)[..., 1:]
    keys = n_messages * cells[..., 1:] + heard - 1
    return th.where(heard != 0, keys, -1)


def listener_bonuses(keys: th.Tensor, counts: th.Tensor, bonus: float) -> th.Tensor:
    """``(..., T)`` float: ``bonus / sqrt(N)`` on each step with a key (:func:`listener_keys`),
    ``N`` its count (at least 1); 0 on the steps before a token was heard."""
    n = counts[keys.clamp_min(0)].clamp_min(1.0)
    return th.where(keys >= 0, bonus / n.sqrt(), 0.0)
