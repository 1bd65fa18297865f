"""SI: IQL with the social-influence reward of Jaques et al. (2019) for the sender."""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import torch as th

from sb3_ctd.channel.protocol import AGENTS
from sb3_ctd.common.buffers import EpisodeBatch, FieldSpec
from sb3_ctd.common.cnet import CNet
from sb3_ctd.common.rollout import StepContext
from sb3_ctd.common.targets import n_step_returns
from sb3_ctd.common.validation import check_non_negative
from sb3_ctd.iql.iql import IQL


def influence_reward(
    receiver_probs: np.ndarray, sender_probs: np.ndarray, mi_table: np.ndarray, actual_token: np.ndarray
) -> np.ndarray:
    """The sender's causal influence on the receiver's next action, in nats, ``(n,)``::

        KL( pi_r(. | o_r^{tau*}) || sum_a' pi_s(a') sum_tau p(tau | a') pi_r(. | o_r^tau) )

    :param receiver_probs: ``(n, K, A)``: the receiver's next-step policy after each token, in the
        order of ``mi_table``'s columns.
    :param sender_probs: ``(n, A_s)``: the sender's policy ``pi_s`` in the state acted in.
    :param mi_table: ``(n, A_s, K)``: ``p(token | sender action)`` of that state (column 0:
        nothing heard).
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
    through the token, so ``p(token | a')`` is the token table of the env's MI source (the
    channel protocol's ``mi`` capability), and the receiver's policy after each token is its
    online network fed, from its recurrent state after o_t, the token variants of its next
    observation (the rest of it is the receiver's own doing).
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

    required_capabilities = ("mi",)

    def __init__(self, policy, env, si_coef: float = 5.0, **kwargs: Any):
        check_non_negative(si_coef=si_coef)
        self.si_coef = float(si_coef)
        super().__init__(policy, env, **kwargs)

    def _extra_fields(self) -> dict[str, FieldSpec]:
        return {**super()._extra_fields(), "si_reward": ((), np.dtype(np.float32))}

    def _pre_step_extras(self, context: StepContext) -> dict[str, np.ndarray]:
        assert self.env is not None and self.channel.mi is not None  # required
        self._token_tables = self.channel.mi.token_tables(self._env_states())
        return super()._pre_step_extras(context)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_token_tables"]

    def _step_extras(
        self, context: StepContext, infos: list[dict[str, Any]], next_obs: dict[str, np.ndarray]
    ) -> dict[str, np.ndarray]:
        reward = self._influence(context, infos, next_obs[AGENTS[1]])
        return {**super()._step_extras(context, infos, next_obs), "si_reward": reward}

    def _influence(
        self, context: StepContext, infos: list[dict[str, Any]], receiver_next: np.ndarray
    ) -> np.ndarray:
        """The influence reward of each env's step (0 on the step that ends its episode)."""
        n = len(infos)
        channel = self.channel
        values = channel.token_table
        variants = channel.with_tokens(receiver_next[:, None], np.arange(len(values)))  # (n, K, d)
        # the receiver's (h, c), each row once per token
        state = cast(
            tuple[th.Tensor, th.Tensor],
            tuple(x[1].repeat_interleave(len(values), dim=0) for x in context.state_after),
        )
        with th.no_grad():
            obs = th.as_tensor(variants.reshape(n * len(values), -1), device=self.device)
            q_receiver = cast(CNet, self.policy.q_net[AGENTS[1]]).step(obs, state).q_values
            receiver_probs = self.policy.probabilities(q_receiver).view(n, len(values), -1)
            sender_probs = self.policy.probabilities(context.q_values[AGENTS[0]])
        actual = channel.token_ids(receiver_next)
        reward = influence_reward(
            receiver_probs.cpu().numpy(), sender_probs.cpu().numpy(), self._token_tables, actual
        )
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
