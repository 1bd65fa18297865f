"""OBL: off-belief learning with the env's exact pi_0 belief (the channel protocol's ``belief``),
or a learned one (:mod:`sb3_ctd.obl.learned_belief`)."""

from __future__ import annotations

from collections import deque
from typing import Any, cast

import numpy as np
import torch as th

from sb3_ctd.channel.protocol import AGENTS, BeliefTracker
from sb3_ctd.channel.sampling import sample_categorical
from sb3_ctd.common.buffers import EpisodeBatch, FieldSpec
from sb3_ctd.common.cnet import CNet
from sb3_ctd.common.q_learning import RecurrentQAlgorithm
from sb3_ctd.common.rollout import StepContext
from sb3_ctd.obl.learned_belief import (
    BeliefReplay,
    BeliefSettings,
    LearnedBelief,
    LearnedBeliefTracker,
    simulate_pi0,
)

#: OBL's beliefs: the env's exact one, or one learned from simulated pi_0 games.
BELIEFS = ("exact", "learned")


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

    With ``belief="learned"`` the draws come from a learned model of the same pi_0 belief (Hu et
    al. 2021; :mod:`sb3_ctd.obl.learned_belief`): per agent an LSTM over its observations and own
    previous actions, trained by cross-entropy on games simulated from real episode starts with the
    agent playing pi_1 and the partner pi_0. The env's ``belief`` capability is still needed: its
    simulator steps the sampled states, and its ``private`` / ``with_private`` turn the model's
    draws into states. The model and its optimizer are saved with the model (``belief_model``,
    ``belief_model.optimizer``) and resume exactly; the simulated games and the kept episode starts
    are not saved (a loaded model simulates new ones before its next belief update), nor is the
    per-env LSTM state along the real episodes (every ``learn`` starts fresh episodes).

    :param temperature: Boltzmann temperature of pi_1 (the paper: 0.1).
    :param belief: ``"exact"`` (the env's exact pi_0 belief) or ``"learned"``.
    :param belief_kwargs: the learned belief's settings (:class:`~sb3_ctd.obl.learned_belief.BeliefSettings`:
        ``hidden_size`` 64, ``learning_rate`` 3e-3, ``train_freq`` 2, ``n_simulated`` 16,
        ``gradient_steps`` 4, ``batch_size`` 32, ``buffer_size`` 2000); only with ``belief="learned"``.
    """

    def __init__(
        self,
        policy,
        env,
        temperature: float = 0.1,
        belief: str = "exact",
        belief_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ):
        if kwargs.get("n_steps", 1) != 1:
            raise ValueError("OBL's targets are its fictitious two-step returns: n_steps must be 1")
        if belief not in BELIEFS:
            raise ValueError(f"belief must be one of {BELIEFS}, got {belief!r}")
        if belief_kwargs and belief != "learned":
            raise ValueError("belief_kwargs are the learned belief's settings: pass belief='learned'")
        BeliefSettings.of(belief_kwargs)  # refused before anything is built
        self.belief = belief
        self.belief_kwargs = dict(belief_kwargs or {})
        self._belief_episodes = 0  # finished real episodes since the last belief update
        super().__init__(policy, env, temperature=temperature, **kwargs)

    required_capabilities = ("belief",)

    def _setup_model(self) -> None:
        super()._setup_model()
        self._belief: BeliefTracker | None = None
        self.belief_model: LearnedBelief | None = None
        if self.belief == "learned":
            self._setup_learned_belief()

    def _setup_learned_belief(self) -> None:
        """The learned belief's model, optimizer, store of simulated games and of episode starts."""
        settings = self.belief_settings
        if self.channel.belief is not None:  # else a model loaded without an env: the saved sizes
            self.belief_sizes = tuple(self.channel.belief.n_private(k) for k in range(len(AGENTS)))
        obs_dims = cast(
            tuple[int, int],
            tuple(int(np.prod(cast(tuple[int, ...], self.observation_space[a].shape))) for a in AGENTS),
        )
        sizes = cast(tuple[int, int], tuple(self.belief_sizes))
        model = LearnedBelief(obs_dims, self.channel.n_actions, sizes, settings.hidden_size).to(self.device)
        model.optimizer = th.optim.Adam(model.parameters(), lr=settings.learning_rate)
        self.belief_model = model
        self._belief_replay = BeliefReplay(settings.buffer_size, self.channel.episode_limit, obs_dims)
        self._belief_starts: deque[Any] = deque(maxlen=settings.buffer_size)

    @property
    def belief_settings(self) -> BeliefSettings:
        """The learned belief's settings (``belief_kwargs`` over the defaults)."""
        return BeliefSettings.of(self.belief_kwargs)

    def _excluded_save_params(self) -> list[str]:
        # the simulated games and the episode starts are not saved: new ones come before an update
        names = ["_belief", "belief_model", "_belief_replay", "_belief_starts"]
        return [*super()._excluded_save_params(), *names]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        names, variables = super()._get_torch_save_params()
        learned = self.belief == "learned"
        return ([*names, "belief_model", "belief_model.optimizer"] if learned else names), variables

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
            self._belief = self._tracker(n_envs)
            self._belief_envs = n_envs
        real = self._env_states()
        if isinstance(self._belief, LearnedBeliefTracker):
            assert self._collector is not None  # made by the rollout step
            starts = self._collector.t == 0
            self._belief.start(starts)
            self._keep_episode_starts(starts)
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

    # ------------------------------------------------------------------ the learned belief
    def _tracker(self, n_envs: int) -> BeliefTracker:
        """The belief along the real episodes of ``n_envs`` envs: the env's exact one or the learned one."""
        belief = self.channel.belief
        assert belief is not None  # required
        if self.belief_model is None:
            return belief.tracker(n_envs)
        return LearnedBeliefTracker(self.belief_model, belief, n_envs)

    def _keep_episode_starts(self, starts: np.ndarray) -> None:
        """Keep the simulator state of the envs whose episode starts now (where pi_0 games begin)."""
        assert self.env is not None
        indices = np.flatnonzero(starts).tolist()
        if indices:
            self._belief_starts.extend(self.env.get_attr("simulator_state", indices=indices))

    def _on_episodes_finished(self, n_finished: int) -> None:
        """The replay ratio's updates, then, with a learned belief, its own every ``train_freq``
        finished episodes (while the targets are OBL's)."""
        super()._on_episodes_finished(n_finished)
        if self.belief_model is None or not self._fictitious_targets or not self._belief_starts:
            return
        self._belief_episodes += n_finished
        rounds, self._belief_episodes = divmod(self._belief_episodes, self.belief_settings.train_freq)
        for _ in range(rounds):
            self._train_belief()

    def _train_belief(self) -> None:
        """Simulate pi_0 games from kept episode starts (each agent playing its pi_1 against a
        uniform partner), store them, and take the belief's cross-entropy updates."""
        model, belief, stack = self.belief_model, self.channel.belief, self.channel.stack
        assert model is not None and belief is not None and stack is not None  # learned, required
        settings = self.belief_settings
        picked = self._rng.integers(0, len(self._belief_starts), size=settings.n_simulated)
        starts = stack([self._belief_starts[i] for i in picked])
        for k in range(len(AGENTS)):
            partner_actions, horizon = self.channel.n_actions[1 - k], self.channel.episode_limit
            game = simulate_pi0(belief, starts, k, self._pi_1(k), partner_actions, horizon, self._rng)
            self._belief_replay.add(k, *game)
        losses = []
        for _ in range(settings.gradient_steps):
            loss = sum(
                model.loss(k, *self._belief_replay.sample(k, settings.batch_size, self._rng, self.device))
                for k in range(len(AGENTS))
            )
            assert isinstance(loss, th.Tensor)
            model.optimizer.zero_grad()
            loss.backward()
            model.optimizer.step()
            losses.append(loss.item())
        self.logger.record("train/belief_loss", float(np.mean(losses)))

    def _pi_1(self, k: int):
        """Agent k's pi_1 for simulated games: Boltzmann over its online Q along the game."""

        def act(obs: np.ndarray, state: tuple[th.Tensor, th.Tensor] | None) -> tuple[np.ndarray, Any]:
            if state is None:
                zeros = th.zeros(len(obs), self.policy.lstm_hidden_size, device=self.device)
                state = (zeros, zeros.clone())
            q_values, state = self._agent_step(k, obs, state)
            return self._sample(q_values), state

        return act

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
