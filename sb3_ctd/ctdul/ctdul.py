"""CTDUL: cheap talk discovery and utilization learning (CTDL, then a utilization learner)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_ctd.channel.protocol import AGENTS
from sb3_ctd.common.buffers import EpisodeBatch
from sb3_ctd.common.cnet import CNetOutput
from sb3_ctd.common.exploration import linear_epsilon
from sb3_ctd.common.policies import MlpLstmPolicy
from sb3_ctd.ctdl.ctdl import CTDL
from sb3_ctd.ctdul.compat import upgrade_saved_ctdul
from sb3_ctd.ctdul.rewards import first_steps, listener_bonuses, listener_keys, one_shot_bonuses
from sb3_ctd.ctdul.switch import check_env_of, greedy_high_mi_fraction
from sb3_ctd.ctdul.utilization import UTILIZATIONS, Utilization
from sb3_ctd.ctdul.validation import check_ctdul_arguments
from sb3_ctd.dial.dial import heard_a_token

DISCOVERY, UTILIZATION = "discovery", "utilization"


class CTDUL(CTDL):
    """Cheap talk discovery and utilization learning (Lo et al. 2023, section 5.2, Algorithm 1).

    Two stages, saved with the model (a resumed run goes on in its stage):

    1. **Discovery**: CTDL (OBL's fictitious targets, the MI reward ``beta`` and the MI loss ``kappa``,
       Boltzmann play at OBL's temperature 0.1). DIAL's replay already collects the episodes in which high
       MI was observed (Algorithm 1).
    2. **Utilization**: a utilization learner (``utilization``, a part of
       :data:`~sb3_ctd.ctdul.utilization.UTILIZATIONS`; by default the paper's independent Q-learning with
       DIAL's updates and discretised hints), so that a protocol can form, with epsilon-greedy play; the
       reward is the task's plus a one-shot MI bonus (:func:`one_shot_bonuses`): ``delivery_bonus`` on the
       first step of an episode acted in a state of high MI, shrinking linearly with that step from the
       earliest such step seen in training (:attr:`mi_origin`) to the episode limit.

    The learner knows where the channel is only through its MI source (the env's, the channel protocol's
    ``mi``, or a learned one: ``mi="learned"``) and what the agents observe: a state has *high MI* when
    its MI reward is at least :attr:`high_mi` bits. With ``beta = kappa = 0`` (the no-MI ablation) every
    MI-derived signal is off: the switch is fixed, DIAL's replay keeps the episodes in which the receiver
    heard a token (DIAL's own rule) and there is no one-shot bonus.

    The paper leaves the switch, the reward after it and the exploration unstated; each is a
    parameter here. ``switch="auto"`` (beyond the paper, which names a fixed switch as its
    limitation) moves on once discovery is consistent: every :attr:`switch_check_freq` episodes
    the greedy policy plays :attr:`switch_check_episodes` episodes on a copy of the env, and when
    it reaches a state of high MI in at least ``switch_threshold`` of them at ``switch_patience``
    checks in a row, utilization starts; ``n_discovery_episodes`` is then the latest switch.
    ``switch="fixed"`` switches after exactly ``n_discovery_episodes`` episodes (the paper's
    reading).

    The constructor takes CTDUL's own parameters and those of its bases that it uses (documented
    below, after CTDUL's own); the rest of the base learners' are fixed: the paper's OBL
    temperature (0.1) and entropy factor (0), one learning rate throughout, DIAL's noise and
    message scale; DIAL's replay has the main replay's ``buffer_size`` and ``batch_size``.

    :param learning_rate: Adam's learning rate in both stages (the paper's 1e-4).
    :param exploration_initial_eps: epsilon at the switch.
    :param exploration_final_eps: the floor of epsilon.
    :param exploration_decay: epsilon falls by this much per env step after the switch.
    :param exploration_repeat: temporally-extended epsilon (after the switch, and in discovery when
        its epsilon is on): an exploratory action is held for ``n ~ Zeta(exploration_repeat)``
        steps (None: one step), so that a receiver that has learned to wait after a token also
        walks the several cells to the exit the token means.
    :param beta: MI reward factor during discovery (the paper: 2.0); with ``kappa``, 0: no MI at all.
    :param kappa: MI loss factor during discovery (the paper: 1.0).
    :param mi: the MI source, ``"exact"`` (the env's) or ``"learned"`` (:class:`~sb3_ctd.ctdl.CTDL`).
    :param belief: discovery's OBL belief, ``"exact"`` or ``"learned"``, with ``belief_kwargs``
        (:class:`~sb3_ctd.obl.OBL`).
    :param n_discovery_episodes: episodes of discovery (fixed switch), or the most of them (auto).
    :param switch: ``"auto"`` or ``"fixed"``.
    :param switch_threshold: the fraction of greedy episodes reaching high MI that counts as
        consistent discovery.
    :param switch_patience: consecutive checks at or above the threshold before the switch.
    :param discovery_targets: ``"obl"`` (CTDL) or ``"iql"`` (double-Q targets during discovery too:
        the paper's IQL + MI + DIAL ablation).
    :param utilization: the utilization learner after the switch, a key of
        :data:`~sb3_ctd.ctdul.utilization.UTILIZATIONS`: ``"dial"`` (IQL + DIAL, the paper's),
        ``"dial_st"`` (with the straight-through DRU), ``"dial_pl"`` (with a positive-listening
        bias), ``"vdn_dial"`` (value decomposition under DIAL) or ``"iql"`` (IQL alone: the
        CTDL + IQL ablation).
    :param utilization_kwargs: the utilization learner's own parameters (its constructor's
        keyword arguments, e.g. ``{"weight": 0.1}`` for ``"dial_pl"``).
    :param iql_lambda: the lambda in [0, 1] of Peng's Q(lambda) targets after the switch
        (:func:`~sb3_ctd.common.targets.lambda_returns`; 1: the Monte-Carlo return within the
        episode, 0: one-step targets). Below 1 a walk is valued by the cells it reached as well as
        by the exit the behaviour took.
    :param delivery_bonus: the one-shot MI bonus after the switch (0: none; none without MI).
    :param listener_bonus: a count-based exploration bonus for the receiver after the switch,
        conditioned on the token it heard: each step after it has been shown a token is paid
        ``listener_bonus / sqrt(N)``, ``N`` the times the receiver has stood on that cell after
        that token since the switch (:func:`listener_bonuses`), so that it walks to the exits
        after a token whose exit it has not yet found instead of waiting on its booth (0: none).
    :param discovery_exploration: ``(initial_eps, final_eps, decay)``: epsilon on top of OBL's
        Boltzmann play during discovery, falling by ``decay`` per env step after the random warm-up
        to ``final_eps``; its actions are held for ``exploration_repeat`` steps. It helps the
        sender find a booth that is a long walk away. None: Boltzmann play only, as in the paper.
    """

    #: Episodes between two checks of the automatic switch.
    switch_check_freq: int = 100
    #: Greedy episodes per check, on a copy of the env.
    switch_check_episodes: int = 20
    #: The MI reward (bits) from which a state counts as high MI.
    high_mi: float = 0.1
    #: DIAL's DRU noise and message scale (:class:`~sb3_ctd.dial.dial.DIALPart`).
    dru_sigma: float = 0.5
    message_scale: float = 5.0

    def __init__(
        self,
        policy: str | type[MlpLstmPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 10_000,
        learning_starts: int = 1000,
        batch_size: int = 32,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 2,
        gradient_steps: int = 1,
        target_update_interval: int = 100,
        max_grad_norm: float = 10.0,
        exploration_initial_eps: float = 0.3,
        exploration_final_eps: float = 0.05,
        exploration_decay: float = 2e-6,
        exploration_repeat: float | None = 2.0,
        beta: float = 2.0,
        kappa: float = 1.0,
        mi: str = "exact",
        belief: str = "exact",
        belief_kwargs: dict[str, Any] | None = None,
        n_discovery_episodes: int = 5_000,
        switch: str = "auto",
        switch_threshold: float = 0.9,
        switch_patience: int = 3,
        discovery_targets: str = "obl",
        utilization: str = "dial",
        utilization_kwargs: dict[str, Any] | None = None,
        iql_lambda: float = 0.8,
        delivery_bonus: float = 0.5,
        listener_bonus: float = 0.1,
        discovery_exploration: tuple[float, float, float] | None = None,
        n_threads: int | None = 1,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        self.discovery_exploration = check_ctdul_arguments(
            switch=switch,
            utilization=utilization,
            discovery_targets=discovery_targets,
            n_discovery_episodes=n_discovery_episodes,
            switch_patience=switch_patience,
            switch_threshold=switch_threshold,
            iql_lambda=iql_lambda,
            delivery_bonus=delivery_bonus,
            listener_bonus=listener_bonus,
            discovery_exploration=discovery_exploration,
        )
        self.n_discovery_episodes = n_discovery_episodes
        self.switch = switch
        self.switch_threshold = float(switch_threshold)
        self.switch_patience = switch_patience
        self.discovery_targets = discovery_targets
        self.utilization = utilization
        self.utilization_kwargs = dict(utilization_kwargs or {})
        self.iql_lambda = float(iql_lambda)
        self.delivery_bonus = float(delivery_bonus)
        self.listener_bonus = float(listener_bonus)
        self.listener_counts: np.ndarray | None = None
        self.mi_origin: int | None = None
        self.stage = DISCOVERY
        self.switch_episode: int | None = None
        self._switch_timestep = 0
        self._switch_checks: list[float] = []
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            final_learning_rate=None,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            target_update_interval=target_update_interval,
            max_grad_norm=max_grad_norm,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            exploration_decay=exploration_decay,
            exploration_repeat=exploration_repeat,
            beta=beta,
            kappa=kappa,
            mi=mi,
            belief=belief,
            belief_kwargs=belief_kwargs,
            n_threads=n_threads,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    # ------------------------------------------------------------------ stages
    @property
    def _utilizing(self) -> bool:
        return self.stage == UTILIZATION

    @property
    def _fictitious_targets(self) -> bool:
        return self.stage == DISCOVERY and self.discovery_targets == "obl"

    def _setup_model(self) -> None:
        if self.saved_version == "0.1.0":
            upgrade_saved_ctdul(self.__dict__)
        super()._setup_model()
        part = UTILIZATIONS[self.utilization]
        self.utilization_part: Utilization = part.build(self, self.utilization_kwargs)
        self.policy.mi_in_q_values = self.stage == DISCOVERY  # a loaded model is in its stage
        self.policy.message_hints = self._utilizing and self.utilization_part.message_hints
        self._check_env: DummyVecEnv | None = None

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_check_env", "utilization_part"]

    def _required_capabilities(self) -> tuple[str, ...]:
        needed = super()._required_capabilities()
        return (*needed, "listener_key") if self.listener_bonus > 0 else needed

    def _high_mi(self, episode: dict[str, np.ndarray]) -> np.ndarray:
        """Whether each step of a stored episode was acted in a state of high MI."""
        return episode["mi"][: int(episode["length"])] >= self.high_mi

    def dial_keeps(self, episode: dict[str, np.ndarray]) -> bool:
        """Which episodes DIAL's replay keeps: those in which high MI was observed (Algorithm 1);
        without MI, DIAL's own rule (the receiver heard a token)."""
        return bool(self._high_mi(episode).any()) if self.uses_mi else heard_a_token(self)(episode)

    def _store_episode(self, episode: dict[str, np.ndarray]) -> None:
        super()._store_episode(episode)
        self.utilization_part.store_episode(episode)
        if self.uses_mi:
            high = np.flatnonzero(self._high_mi(episode))
            if len(high) and (self.mi_origin is None or high[0] < self.mi_origin):
                self.mi_origin = int(high[0])
        if self._utilizing and self.listener_bonus > 0:
            keys, n_keys = self._listener_keys(th.as_tensor(episode[f"obs/{AGENTS[1]}"]))
            self.listener_counts = np.zeros(n_keys) if self.listener_counts is None else self.listener_counts
            np.add.at(self.listener_counts, keys[keys >= 0].numpy(), 1.0)

    def _listener_keys(self, receiver: th.Tensor) -> tuple[th.Tensor, int]:
        """:func:`listener_keys` of receiver observations ``(..., T + 1, obs_dim)``, and their number."""
        channel, key = self.channel, self.channel.listener_key
        assert key is not None  # required
        n_messages = len(channel.message_actions)
        return listener_keys(channel.token_ids(receiver), key(receiver), n_messages), n_messages * key.n_keys

    def _on_episodes_finished(self, n_finished: int) -> None:
        super()._on_episodes_finished(n_finished)
        if self.stage == DISCOVERY and self._discovery_done(n_finished):
            self.start_utilization()

    def _discovery_done(self, n_finished: int) -> bool:
        """The switch rule: the latest switch, or (``"auto"``, with MI) consistent high MI."""
        if self._episode_num >= self.n_discovery_episodes:
            return True
        checks_now = self._episode_num // self.switch_check_freq != (
            (self._episode_num - n_finished) // self.switch_check_freq
        )
        if not self.uses_mi or self.switch == "fixed" or not checks_now:
            return False
        self._switch_checks.append(self.greedy_high_mi_fraction())
        recent = self._switch_checks[-self.switch_patience :]
        self.logger.record("utilization/switch_check", self._switch_checks[-1])
        return len(recent) == self.switch_patience and min(recent) >= self.switch_threshold

    def greedy_high_mi_fraction(self) -> float:
        """The fraction of greedy episodes, on a copy of the env, that reach a state of high MI."""
        assert self.env is not None
        if self._check_env is None:
            self._check_env = check_env_of(self.env)
        checks = self.switch_check_episodes
        fraction = greedy_high_mi_fraction(
            self, self._check_env, checks, self.high_mi, seed=self._episode_num
        )
        self.policy.set_training_mode(True)
        return fraction

    def start_utilization(self) -> None:
        """Switch to utilization now: the utilization learner's targets, play and losses."""
        self.stage = UTILIZATION
        self.switch_episode = self._episode_num
        self._switch_timestep = self.num_timesteps
        self.policy.message_hints = self.utilization_part.message_hints
        self.policy.mi_in_q_values = False  # with MI value heads: the task head's Q from now on
        for buffer in (self.replay_buffer, *self.utilization_part.buffers()):
            buffer.clear_cache()  # the cached target outputs were OBL's
        if getattr(self, "_logger", None) is not None:  # no logger before the first learn()
            self.logger.record("utilization/switch_episode", self._episode_num)
        if self.verbose >= 1:
            print(f"CTDUL: utilization from episode {self._episode_num}")

    # ------------------------------------------------------------------ behaviour
    @property
    def exploration_rate(self) -> float:
        """During discovery the discovery epsilon (0 by default: OBL's Boltzmann play only),
        decaying after the random warm-up; after the switch, epsilon decays from the switch's."""
        if self.stage == DISCOVERY:
            schedule = self.discovery_exploration
            return 0.0 if schedule is None else linear_epsilon(*schedule, self._steps_after_warm_up)
        steps = self.num_timesteps - self._switch_timestep
        return linear_epsilon(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_decay, steps
        )

    def _exploit_actions(self, q_values: dict[str, th.Tensor]) -> np.ndarray:
        if self._utilizing:
            return self.utilization_part.exploit_actions(q_values)
        return super()._exploit_actions(q_values)

    def _env_actions(self, actions: np.ndarray, messages: dict[str, th.Tensor]) -> np.ndarray:
        actions = super()._env_actions(actions, messages)
        return self.utilization_part.env_actions(actions, messages) if self._utilizing else actions

    # ------------------------------------------------------------------ targets, rewards and losses
    def _target_outputs(self, batch: EpisodeBatch, agent_index: int) -> th.Tensor:
        if self._fictitious_targets:
            return super()._target_outputs(batch, agent_index)
        return self.utilization_part.target_outputs(batch, agent_index)

    def _td_targets(
        self, batch: EpisodeBatch, agent_index: int, q_online: th.Tensor, target_outputs: th.Tensor
    ) -> th.Tensor:
        """OBL's fictitious targets in discovery (``discovery_targets="obl"``), else the
        utilization learner's (IQL's, in the IQL + MI + DIAL ablation's discovery too)."""
        if self._fictitious_targets:
            return super()._td_targets(batch, agent_index, q_online, target_outputs)
        return self.utilization_part.td_targets(batch, agent_index, q_online, target_outputs)

    def _rewards(self, batch: EpisodeBatch, agent_index: int | None = None) -> th.Tensor:
        if self._utilizing:
            return self.utilization_part.rewards(batch, agent_index)
        return super()._rewards(batch, agent_index)

    def utilization_bonuses(self, batch: EpisodeBatch, agent_index: int | None) -> th.Tensor:
        """``(B, T)``: the one-shot MI bonus (with MI), and the listener bonus on the receiver's."""
        bonus = th.zeros_like(batch.rewards)
        if self.uses_mi and self.delivery_bonus:
            high = (batch.extras["mi"] >= self.high_mi) & batch.mask
            origin = 0 if self.mi_origin is None else self.mi_origin
            limit = self.channel.episode_limit
            bonus = one_shot_bonuses(first_steps(high), self.delivery_bonus, limit, origin)
        if agent_index == 1 and self.listener_counts is not None:  # the receiver's targets only
            keys = self._listener_keys(batch.observations[AGENTS[1]])[0]
            counts = th.as_tensor(self.listener_counts, dtype=th.float32, device=keys.device)
            bonus = bonus + listener_bonuses(keys, counts, self.listener_bonus) * batch.mask
        return bonus

    def _losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        if self._utilizing:
            return self.utilization_part.losses(batch, online)
        return super()._losses(batch, online)

    # ------------------------------------------------------------------ saving
    def save_replay_buffer(self, path) -> None:
        """The main replay and, beside it, what the utilization learner keeps."""
        super().save_replay_buffer(path)
        self.utilization_part.save(path)

    def load_replay_buffer(self, path) -> None:
        super().load_replay_buffer(path)
        self.utilization_part.load(path)

    def set_parameters(self, load_path_or_dict, exact_match: bool = True, device="auto") -> None:
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)
        for buffer in self.utilization_part.buffers():
            buffer.clear_cache()

    def _dump_logs(self) -> None:
        self.logger.record("utilization/stage", float(self._utilizing))
        super()._dump_logs()
