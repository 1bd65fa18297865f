"""OBL: off-belief learning with the env's exact pi_0 belief (the channel protocol's ``belief``)."""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import torch as th

from sb3_ctd.channel.protocol import AGENTS, BeliefTracker
from sb3_ctd.channel.sampling import sample_categorical
from sb3_ctd.common.buffers import EpisodeBatch, FieldSpec
from sb3_ctd.common.cnet import CNet
from sb3_ctd.common.q_learning import RecurrentQAlgorithm
from sb3_ctd.common.rollout import StepContext


class OBL(RecurrentQAlgorithm):
    """Off-belief learning (Hu et al. 2021) with an exact belief, pi_0 = uniform random play.

    The target for agent i's real transition at t is fictitious: a state s'_t is drawn from i's
    pi_0 belief given its own history, stepped with i's real action and the partner's pi_1 action,
    then both act once more with pi_1 (Boltzmann over Q, temperature 0.1)::

        G'_t = r'_t + gamma * r'_{t+1} + gamma^2 * max_a Qhat(a | tau'_{t+2})

    and a fictitious terminal step stops the sum. The partner's pi_1 action at s'_t comes from its
    own real recurrent state fed the fictitious observation.

    Fictitious *transitions* are simulated at rollout time (they need pi_1 at that moment, as in the
    paper) and stored: agent i's two fictitious observations, the fictitious rewards, terminal flags
    and MI rewards. The *target* is computed at training time with the current target network,
    branching off the target LSTM's state along the real history: fresher than the paper's targets
    precomputed at rollout time, for the same cost.

    The belief and the simulator its draws are stepped with are the env's (the channel protocol's
    ``belief`` capability: on PBMaze its HMM, with each episode's decoy layout); the MI of the
    fictitious states comes from its ``mi`` capability where the learner shapes with MI.

    The real behaviour is pi_1 itself; ``exploration_initial_eps`` / ``exploration_final_eps`` /
    ``exploration_decay`` (default 0: the CTD paper gives OBL no epsilon) mix epsilon-uniform play
    into it, as the R2D2-style epsilon-greedy actors OBL was introduced with do. The partner's
    actions in fictitious steps stay pure pi_1: epsilon changes which histories are visited, never
    what the targets assume of the partner.

    :param temperature: Boltzmann temperature of pi_1 (the paper: 0.1).
    """

    def __init__(self, policy, env, temperature: float = 0.1, **kwargs: Any):
        if kwargs.get("n_steps", 1) != 1:
            raise ValueError("OBL's targets are its fictitious two-step returns: n_steps must be 1")
        super().__init__(policy, env, temperature=temperature, **kwargs)

    required_capabilities = ("belief",)

    def _setup_model(self) -> None:
        super()._setup_model()
        self._belief: BeliefTracker | None = None

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_belief"]

    @property
    def _stores_fictitious_mi(self) -> bool:
        """Whether the fictitious states' MI rewards are stored (by the MI-shaping learners)."""
        return False

    def _extra_fields(self) -> dict[str, FieldSpec]:
        fields = super()._extra_fields()
        for agent in AGENTS:
            # Space.shape is Optional; the agents' spaces have one
            dim = int(np.prod(cast(tuple[int, ...], self.observation_space[agent].shape)))
            fields[f"fict_obs/{agent}"] = ((2, dim), np.dtype(np.float32))
            fields[f"fict_rewards/{agent}"] = ((2,), np.dtype(np.float32))
            fields[f"fict_dones/{agent}"] = ((2,), np.dtype(bool))
            if self._stores_fictitious_mi:
                fields[f"fict_mi/{agent}"] = ((2,), np.dtype(np.float32))
        return fields

    # ------------------------------------------------------------------ rollout: fictitious steps
    @property
    def _fictitious_targets(self) -> bool:
        """Whether the targets are OBL's (a learner that switches to other targets skips the
        simulation of fictitious steps, whose stored fields then stay 0)."""
        return True

    def _pre_step_extras(self, context: StepContext) -> dict[str, np.ndarray]:
        extras = super()._pre_step_extras(context)
        if not self._fictitious_targets:
            return extras
        assert self.env is not None and self.channel.belief is not None  # required
        n_envs = self.env.num_envs
        if self._belief is None or getattr(self, "_belief_envs", None) != n_envs:
            self._belief = self.channel.belief.tracker(n_envs)
            self._belief_envs = n_envs
        real = self._env_states()
        extras.update(self._fictitious_steps(real, context))
        self._belief.advance(real, context.actions)
        return extras

    def _fictitious_steps(self, real: Any, context: StepContext) -> dict[str, np.ndarray]:
        """Two fictitious steps from each agent's belief; that agent's observations, rewards, ends
        (and MI rewards, where stored).

        Both learners' continuations advance together, so that each network reads the fictitious
        observations it is given at one step in one call (four calls a step instead of six).
        """
        belief, tracker = self.channel.belief, self._belief
        assert belief is not None and tracker is not None  # made by _pre_step_extras
        n = len(context.actions)
        fict = [tracker.sample(k, real, self._rng) for k in range(2)]  # s'_t for learner k
        before = [(context.state_before.h[j], context.state_before.c[j]) for j in range(2)]
        after = [(context.state_after.h[j], context.state_after.c[j]) for j in range(2)]
        # step 1: learner k's real action; its partner 1-k reads s'_t from its real state (one call
        # per network: the sender is the receiver's partner and the other way round)
        first, partner_state = [], []
        for k in range(2):
            q_p, state = self._agent_step(1 - k, belief.observe(fict[k], 1 - k), before[1 - k])
            partner_state.append(state)
            joint = _joint(k, context.actions[:, k], self._sample(q_p))
            first.append(belief.step(fict[k], *joint, self._rng))
        # step 2: network j reads its learner's continuation (k = j, from the real state after o_t)
        # and its partner's (k = 1 - j, from the state after s'_t), stacked into one batch
        # [k][j]: agent j's action in learner k's continuation (each filled by the loop below)
        actions = cast(list[list[np.ndarray]], [[None, None], [None, None]])
        for j in range(2):
            obs = np.concatenate([belief.observe(first[k][0], j) for k in (j, 1 - j)])
            state = cast(
                tuple[th.Tensor, th.Tensor],
                tuple(th.cat([a, p]) for a, p in zip(after[j], partner_state[1 - j])),
            )
            q, _ = self._agent_step(j, obs, state)
            drawn = self._sample(q)
            actions[j][j], actions[1 - j][j] = drawn[:n], drawn[n:]
        extras: dict[str, np.ndarray] = {}
        for k, learner in enumerate(AGENTS):
            first_states, first_rewards, first_ends = first[k]
            second_states, second_rewards, second_ends = belief.step(
                first_states, actions[k][0], actions[k][1], self._rng
            )
            extras[f"fict_obs/{learner}"] = np.stack(
                [belief.observe(first_states, k), belief.observe(second_states, k)], axis=1
            )
            extras[f"fict_rewards/{learner}"] = np.stack([first_rewards, second_rewards], axis=1)
            extras[f"fict_dones/{learner}"] = np.stack([first_ends, second_ends], axis=1)
            if self._stores_fictitious_mi:
                extras[f"fict_mi/{learner}"] = np.stack(
                    [self._states_mi(fict[k]), self._states_mi(first_states)], axis=1
                )
        return extras

    def _states_mi(self, states: Any) -> np.ndarray:
        """The MI reward of a batch of the env's states, ``(n,)`` bits (the MI-shaping learners')."""
        raise NotImplementedError

    def _agent_step(
        self, k: int, obs: np.ndarray, state: tuple[th.Tensor, th.Tensor]
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """Agent k's online Q-values and new recurrent state after reading ``obs`` from ``state``."""
        with th.no_grad():
            out = cast(CNet, self.policy.q_net[AGENTS[k]]).step(th.as_tensor(obs, device=self.device), state)
        return out.q_values, out.state

    def _sample(self, q_values: th.Tensor) -> np.ndarray:
        """One pi_1 action per row: Boltzmann over Q at the policy's temperature."""
        return sample_categorical(self.policy.probabilities(q_values).cpu().numpy(), self._rng)

    # ------------------------------------------------------------------ training: fictitious targets
    def _target_outputs(self, batch: EpisodeBatch, agent_index: int) -> th.Tensor:
        """The bootstrap ``max_a Qhat(a | tau'_{t+2})`` of each step's fictitious continuation, ``(B, T)``:
        the target LSTM run along the real history, then fed the two fictitious observations."""
        agent = AGENTS[agent_index]
        net = cast(CNet, self.policy.q_net_target[agent])
        h, c = net.states_along(batch.observations[agent][:, :-1].transpose(0, 1))  # (T, B, H)
        horizon, n = h.shape[:2]
        fict = batch.extras[f"fict_obs/{agent}"].transpose(0, 1).reshape(horizon * n, 2, -1).transpose(0, 1)
        features, state = net.lstm(fict, (h.reshape(1, horizon * n, -1), c.reshape(1, horizon * n, -1)))
        q_values = net._heads(features[1], state).q_values  # only tau'_{t+2} is bootstrapped on
        return q_values.max(-1).values.reshape(horizon, n).transpose(0, 1)

    def _fictitious_rewards(self, batch: EpisodeBatch, agent: str) -> th.Tensor:
        """The rewards ``(r'_t, r'_{t+1})`` of ``agent``'s fictitious continuation, ``(B, T, 2)``."""
        return batch.extras[f"fict_rewards/{agent}"]

    def _td_targets(
        self, batch: EpisodeBatch, agent_index: int, q_online: th.Tensor, target_outputs: th.Tensor
    ) -> th.Tensor:
        """``G'_t = r'_t + gamma r'_{t+1} + gamma^2 bootstrap``; a fictitious terminal stops the sum."""
        agent = AGENTS[agent_index]
        rewards = self._fictitious_rewards(batch, agent)
        alive = (~batch.extras[f"fict_dones/{agent}"]).float()
        g = self.gamma
        return rewards[..., 0] + g * alive[..., 0] * (rewards[..., 1] + g * alive[..., 1] * target_outputs)


def _joint(k: int, learner_action: np.ndarray, partner_action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sender action, receiver action) given agent k's and its partner's."""
    return (learner_action, partner_action) if k == 0 else (partner_action, learner_action)
