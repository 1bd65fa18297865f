"""MAA2C: multi-agent advantage actor-critic with recurrent actors and a centralised state critic."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from sb3_ctd.channel.protocol import AGENTS
from sb3_ctd.common.buffers import EpisodeBatch, EpisodeReplayBuffer, FieldSpec
from sb3_ctd.common.cnet import CNetOutput
from sb3_ctd.common.global_state import GlobalStateAlgorithm
from sb3_ctd.common.rollout import StepContext
from sb3_ctd.common.targets import masked_mean, n_step_returns
from sb3_ctd.common.validation import check_non_negative
from sb3_ctd.maa2c.policies import MAA2CPolicy


class OnPolicyEpisodeBuffer(EpisodeReplayBuffer):
    """The episodes of the next on-policy update: :meth:`sample` returns all of them, in order."""

    def sample(self, batch_size: int, rng: np.random.Generator) -> EpisodeBatch:
        if len(self) == 0:
            raise RuntimeError("no episodes collected")
        return self.get(np.arange(len(self)))

    def reset(self) -> None:
        """Forget every episode (after the update that used them)."""
        self.pos, self.full = 0, False


class MAA2C(GlobalStateAlgorithm):
    """Multi-agent A2C (Papoudakis et al. 2021's MAA2C) for the agents of a cheap-talk env.

    Each agent has its own recurrent actor (the C-Net body, its outputs read as logits; no
    parameter sharing, as in the other learners), and one centralised critic ``V(s)`` of the
    global state (hidden 32) scores the team. Every ``batch_size`` finished episodes (the paper's
    batch, 32) there is ``gradient_steps`` (1) update of actors and critic on exactly those
    episodes, which are then dropped:

    - the critic regresses ``n_steps``-step returns (5, EPyMARL's MAA2C) bootstrapped by the
      critic's target copy, ``G_t = sum_{i<n} gamma^i r_{t+i} + gamma^n V'(s_{t+n})``, cut at the
      episode's end (the time limit counts as terminal, as in the Q-learners);
    - each actor follows ``-rho_t log pi(a_t | tau_t) A_t - ent_coef H(pi(. | tau_t))`` with the
      shared advantage ``A_t = G_t - V(s_t)`` and ``rho_t = pi(a_t | tau_t) / mu(a_t | tau_t)``
      (no gradient): ``mu`` is the behaviour the action was drawn from, the softmax policy mixed
      with epsilon-uniform play (the paper's epsilon 1.0 -> 0.1, decaying 1e-5 per step, after
      1000 uniformly random steps), stored per step, so the policy gradient stays that of the
      actors' own policy. ``rho <= 7`` when the update follows the collection at once.

    Actor and critic have their own learning rates (1e-4 each, the paper's) in one Adam with two
    parameter groups, clipped together. The critic's target is copied every
    ``target_update_interval`` updates, by default every update, the bootstrap of standard A2C:
    with one update per 32 episodes, the Q-learners' 100 updates would leave it 3 200 episodes old.

    MAA2C is on-policy: it extends the package's episode loop
    (:class:`~sb3_ctd.common.base.RecurrentMultiAgentAlgorithm`), not its Q-learning base, with an
    on-policy buffer that holds one update's episodes (:class:`OnPolicyEpisodeBuffer`, the model's
    ``rollout_buffer``). SB3's ``OnPolicyAlgorithm`` and its rollout buffer do not fit: the critic
    needs the global state, which is not an observation, the two actors need one recurrent state
    each through whole episodes (sb3-contrib's recurrent buffers carry one LSTM over one
    observation), and the actions need their behaviour probabilities under epsilon.

    :param learning_rate: the actors' learning rate (the paper: 1e-4), or a schedule.
    :param critic_learning_rate: the critic's learning rate (the paper: 1e-4).
    :param batch_size: finished episodes per update (the paper: 32).
    :param n_steps: length of the critic's and the advantages' reward sums.
    :param ent_coef: weight of the actors' entropy bonus.
    :param temperature: the actors' softmax temperature (the paper: 1.0).
    :param target_update_interval: copy the critic to its target every this many updates.
    :param kwargs: see :class:`~sb3_ctd.common.base.RecurrentMultiAgentAlgorithm` (``gamma``,
        ``learning_starts``, ``gradient_steps``, ``max_grad_norm``, ...). ``policy_kwargs`` may set
        ``critic_hidden_size`` (32).
    """

    policy_aliases = {"MlpLstmPolicy": MAA2CPolicy}
    episode_buffer_attribute = "rollout_buffer"
    policy: MAA2CPolicy
    rollout_buffer: OnPolicyEpisodeBuffer

    def __init__(
        self,
        policy,
        env,
        learning_rate: float = 1e-4,
        critic_learning_rate: float = 1e-4,
        batch_size: int = 32,
        n_steps: int = 5,
        ent_coef: float = 0.01,
        temperature: float = 1.0,
        target_update_interval: int = 1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.1,
        exploration_decay: float = 1e-5,
        **kwargs: Any,
    ):
        if kwargs.get("exploration_repeat") is not None:
            raise ValueError(
                "MAA2C does not take exploration_repeat: its importance weights are those of one-step "
                "epsilon-uniform play"
            )
        if isinstance(critic_learning_rate, bool) or not isinstance(critic_learning_rate, int | float):
            raise ValueError(f"critic_learning_rate must be a number > 0, got {critic_learning_rate!r}")
        if not critic_learning_rate > 0:
            raise ValueError(f"critic_learning_rate must be > 0, got {critic_learning_rate!r}")
        check_non_negative(ent_coef=ent_coef)
        self.critic_learning_rate = float(critic_learning_rate)
        self.ent_coef = float(ent_coef)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            batch_size=batch_size,
            n_steps=n_steps,
            temperature=temperature,
            target_update_interval=target_update_interval,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            exploration_decay=exploration_decay,
            **kwargs,
        )

    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.policy, MAA2CPolicy):
            raise ValueError(f"MAA2C needs an MAA2CPolicy (with a critic), got {type(self.policy).__name__}")

    def _make_episode_buffer(self, obs_dims: dict[str, int]) -> OnPolicyEpisodeBuffer:
        """Room for exactly one update's ``batch_size`` episodes."""
        limit = self.channel.episode_limit
        size = self.batch_size * limit
        return OnPolicyEpisodeBuffer(size, limit, obs_dims, self._extra_fields(), self.device)

    # ------------------------------------------------------------------ rollout
    def _extra_fields(self) -> dict[str, FieldSpec]:
        return {**super()._extra_fields(), "behaviour_log_prob": ((len(AGENTS),), np.dtype(np.float32))}

    def _pre_step_extras(self, context: StepContext) -> dict[str, np.ndarray]:
        """Also ``log mu(a_t)`` of each agent's action: uniform in the warm-up, else the softmax
        policy mixed with epsilon-uniform play (what :meth:`_select_actions` drew from)."""
        n_actions = self.action_space.nvec
        if self.num_timesteps < self.learning_starts:
            mu = np.broadcast_to(1.0 / n_actions, context.actions.shape)
        else:
            # per agent: the agents may have different numbers of actions
            probs = [self.policy.probabilities(context.q_values[a]).cpu().numpy() for a in AGENTS]
            actions = context.actions
            chosen = [np.take_along_axis(p, actions[:, k, None], -1)[:, 0] for k, p in enumerate(probs)]
            taken = np.stack(chosen, 1)
            epsilon = self.exploration_rate
            mu = (1.0 - epsilon) * taken + epsilon / n_actions
        return {**super()._pre_step_extras(context), "behaviour_log_prob": np.log(mu).astype(np.float32)}

    def _store_episode(self, episode: dict[str, np.ndarray]) -> None:
        """Collect the episode; with ``batch_size`` of them, update on them and drop them."""
        self.rollout_buffer.add(episode)
        if len(self.rollout_buffer) >= self.batch_size:
            if self.gradient_steps:
                self.train(self.gradient_steps, self.batch_size)
            self.rollout_buffer.reset()

    # ------------------------------------------------------------------ training
    def _update_learning_rate(self, optimizers) -> None:
        """The actors' (scheduled) learning rate, then the critic's in its own parameter group."""
        super()._update_learning_rate(optimizers)
        self.logger.record("train/critic_learning_rate", self.critic_learning_rate)
        optimizer = optimizers[0] if isinstance(optimizers, list) else optimizers
        optimizer.param_groups[1]["lr"] = self.critic_learning_rate

    def _returns(self, batch: EpisodeBatch) -> th.Tensor:
        """The critic's ``n_steps`` targets ``G_t``, ``(B, T)`` (no gradient)."""
        with th.no_grad():
            next_values = self.policy.critic_target(batch.extras["next_state"])
            return n_step_returns(self._rewards(batch), batch.dones, next_values, self.gamma, self.n_steps)

    def _losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        """The critic's loss and each actor's policy-gradient and entropy terms."""
        values = self.policy.critic(batch.extras["state"])
        returns = self._returns(batch)
        advantages = (returns - values).detach()
        losses = {"critic_loss": 0.5 * masked_mean((returns - values) ** 2, batch.mask)}
        for k, agent in enumerate(AGENTS):
            log_probs = th.log_softmax(online[agent].q_values[:, :-1] / self.temperature, dim=-1)
            taken = log_probs.gather(-1, batch.actions[..., k : k + 1]).squeeze(-1)
            rho = th.exp(taken.detach() - batch.extras["behaviour_log_prob"][..., k])
            losses[f"{agent}_actor_loss"] = -masked_mean(rho * taken * advantages, batch.mask)
            if self.ent_coef:
                entropy = -(log_probs.exp() * log_probs).sum(-1)
                losses[f"{agent}_entropy_loss"] = -self.ent_coef * masked_mean(entropy, batch.mask)
        return losses
