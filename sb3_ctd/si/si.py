"""SI: IQL with the social-influence reward of Jaques et al. (2019) for the sender."""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import torch as th

from sb3_ctd.common.buffers import EpisodeBatch, FieldSpec
from sb3_ctd.common.cnet import CNet
from sb3_ctd.common.rollout import StepContext
from sb3_ctd.common.targets import n_step_returns
from sb3_ctd.common.validation import check_non_negative
from sb3_ctd.iql.iql import IQL
from sb3_ctd.maze.core import ACTION_TOKEN, TOKEN_VALUES

#: Column of each token value in ``mi_table``: 0 -> 0, -1 -> 1, +1 -> 2.
_TOKEN_COLUMN = {value: column for column, value in enumerate(TOKEN_VALUES)}


def influence_reward(
    receiver_probs: np.ndarray, sender_probs: np.ndarray, mi_table: np.ndarray, actual_token: np.ndarray
) -> np.ndarray:
    """The sender's causal influence on the receiver's next action, in nats, ``(n,)``::

        KL( pi_r(. | o_r^{tau*}) || sum_a' pi_s(a') sum_tau p(tau | a') pi_r(. | o_r^tau) )

    :param receiver_probs: ``(n, 3, A)``: the receiver's next-step policy after each token, in the
        order of ``mi_table``'s columns ``(0, -1, +1)``.
    :param sender_probs: ``(n, 7)``: the sender's policy ``pi_s`` in the state acted in.
    :param mi_table: ``(n, 7, 3)``: ``p(token | sender action)`` of that state.
    :param actual_token: ``(n,)``: the column of the token the receiver actually got.

    A state whose channel is dead (every action sends token 0 with probability 1) gets exactly 0:
    there the receiver's next observation does not depend on the sender's action.
    """
    receiver_probs = np.asarray(receiver_probs, dtype=np.float64)
    token_marginal = np.einsum("na,nat->nt", sender_probs, mi_table)  # p(tau) under pi_s
    marginal = np.einsum("nt,nta->na", token_marginal, receiver_probs)
    actual = receiver_probs[np.arange(len(actual_token)), actual_token]
    tiny = 1e-12
    kl = (actual * (np.log(np.maximum(actual, tiny)) - np.log(np.maximum(marginal, tiny)))).sum(-1)
    dead = np.asarray(mi_table)[..., 1:].max(axis=(-2, -1)) == 0.0
    return np.where(dead, 0.0, np.maximum(kl, 0.0)).astype(np.float32)


class SI(IQL):
    """IQL + the social-influence reward (Jaques et al. 2019) on the sender, coefficient 5.0.

    The sender's training reward at step t is ``r_t + si_coef * c_t`` with ``c_t`` the KL between
    the receiver's policy at t+1 after the sender's actual action and its marginal over the
    sender's counterfactual actions a' ~ pi_s (:func:`influence_reward`). The counterfactuals come
    from the simulator: the receiver's next observation depends on the sender's action only
    through the token, so ``p(token | a')`` is the step's ``info["mi_table"]``, and the receiver's
    policy after each of the 3 tokens is its online network fed, from its recurrent state after
    o_t, the 3 token variants of its next observation (its cell after the step is its own doing).
    The "actual" term is the policy after the token actually received (with a noisy booth, a
    dropped hint counts as the token 0 it produced). Both policies are Boltzmann over the online
    Q-values at the temperature (1.0): the receiver's ``pi_r``, the sender's ``pi_s``; the sender's
    epsilon-greedy exploration is not part of ``pi_s``.

    The reward is computed at rollout time (it needs the receiver's recurrent state and its policy
    of that moment, as in Jaques et al.) and stored per step (``si_reward``, in nats, unscaled), so
    training costs no more than IQL's. A step that ends the episode gets 0: the receiver takes no
    further action to influence. The receiver learns on the task reward alone.

    :param si_coef: the social-influence reward coefficient (the paper: 5.0).
    :param kwargs: see :class:`~sb3_ctd.iql.IQL`.
    """

    def __init__(self, policy, env, si_coef: float = 5.0, **kwargs: Any):
        check_non_negative(si_coef=si_coef)
        self.si_coef = float(si_coef)
        super().__init__(policy, env, **kwargs)

    def _extra_fields(self) -> dict[str, FieldSpec]:
        return {**super()._extra_fields(), "si_reward": ((), np.dtype(np.float32))}

    def _step_extras(self, context: StepContext, infos: list[dict[str, Any]]) -> dict[str, np.ndarray]:
        return {**super()._step_extras(context, infos), "si_reward": self._influence(context, infos)}

    def _influence(self, context: StepContext, infos: list[dict[str, Any]]) -> np.ndarray:
        """The influence reward of each env's step (0 on the step that ends its episode)."""
        n = len(infos)
        maze = self.maze
        cells = np.array([maze.receiver_cell(*info["receiver_pos"]) for info in infos])
        variants = maze.receiver_observation(cells[:, None], np.array(TOKEN_VALUES)[None, :])  # (n, 3, d)
        # the receiver's (h, c), each row once per token
        state = cast(
            tuple[th.Tensor, th.Tensor],
            tuple(x[1].repeat_interleave(len(TOKEN_VALUES), dim=0) for x in context.state_after),
        )
        with th.no_grad():
            obs = th.as_tensor(variants.reshape(n * len(TOKEN_VALUES), -1), device=self.device)
            q_receiver = cast(CNet, self.policy.q_net["receiver"]).step(obs, state).q_values
            receiver_probs = self.policy.probabilities(q_receiver).view(n, len(TOKEN_VALUES), -1)
            sender_probs = self.policy.probabilities(context.q_values["sender"])
        delivered = np.array([bool(info["message_delivered"]) for info in infos])
        tokens = ACTION_TOKEN[context.actions[:, 0]] * delivered
        actual = np.array([_TOKEN_COLUMN[int(token)] for token in tokens])
        table = np.stack([info["mi_table"] for info in infos])
        reward = influence_reward(receiver_probs.cpu().numpy(), sender_probs.cpu().numpy(), table, actual)
        ended = np.array([bool(info.get("terminal_observation") is not None) for info in infos])
        return np.where(ended, 0.0, reward).astype(np.float32)

    def _td_targets(
        self, batch: EpisodeBatch, agent_index: int, q_online: th.Tensor, target_outputs: th.Tensor
    ) -> th.Tensor:
        """IQL's double-Q ``n_steps`` targets, the sender's with the influence reward added."""
        best = q_online[:, 1:].argmax(-1, keepdim=True)
        next_value = target_outputs.gather(-1, best).squeeze(-1)
        rewards = self._rewards(batch)
        if agent_index == 0:  # the sender
            rewards = rewards + self.si_coef * batch.extras["si_reward"]
        return n_step_returns(rewards, batch.dones, next_value, self.gamma, self.n_steps)
