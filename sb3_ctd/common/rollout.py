"""Collecting episodes: the rollout loop of the learner base.

:class:`EpisodeRolloutAlgorithm` steps the two agents' recurrent policy in lockstep over
``n_envs`` environments, stores each finished episode whole, with the per-step fields a learner
asks for, and hands it to the learner (:meth:`_store_episode`, :meth:`_on_episodes_finished`).
The update happens inside the env step that finished an episode, before callbacks run, so a
callback that stops training leaves a state that resumes exactly. The learner base
(:class:`~sb3_ctd.common.base.RecurrentMultiAgentAlgorithm`) builds on it.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from typing import Any, NamedTuple, TypeVar, cast

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.utils import obs_as_tensor, safe_mean

from sb3_ctd.channel.protocol import AGENTS, ChannelProtocol
from sb3_ctd.common.buffers import EpisodeCollector, FieldSpec
from sb3_ctd.common.cnet import LSTMStates, reset_states
from sb3_ctd.common.exploration import ExplorationMixin
from sb3_ctd.common.save_util import CheckedFilesMixin

SelfRollout = TypeVar("SelfRollout", bound="EpisodeRolloutAlgorithm")


class StepContext(NamedTuple):
    """What the learner knew when it chose the joint action of one vectorised step."""

    observations: dict[str, np.ndarray]  # agent -> (n_envs, obs_dim)
    state_before: LSTMStates  # recurrent state before reading these observations
    state_after: LSTMStates  # recurrent state after reading them (the Q-values' state)
    q_values: dict[str, th.Tensor]  # agent -> (n_envs, n_actions)
    messages: dict[str, th.Tensor]  # agent -> (n_envs,): the C-Net's real-valued messages
    actions: np.ndarray  # (n_envs, n_agents): the actions sent to the envs


class EpisodeRolloutAlgorithm(ExplorationMixin, CheckedFilesMixin):
    """Whole episodes from lockstep envs, with the hooks through which a learner shapes them:

    - :meth:`_extra_fields` registers per-step fields stored with each episode;
    - :meth:`_pre_step_extras` / :meth:`_step_extras` fill them at rollout time (from the envs'
      states before the step, or from the step's ``info``);
    - :meth:`_exploit_actions` (:class:`~sb3_ctd.common.exploration.ExplorationMixin`) is the
      policy the behaviour mixes with epsilon-uniform play; :meth:`_env_actions` maps the chosen
      actions to what the envs are sent (DIAL's discretised hints);
    - :meth:`_store_episode` and :meth:`_on_episodes_finished` decide when updates run.
    """

    n_threads: int | None
    channel: ChannelProtocol
    _last_obs: dict[str, np.ndarray] | None  # Dict observations
    _collector: EpisodeCollector | None
    _lstm_states: LSTMStates | None
    _delivery_window: deque[float]
    _env_states_batch: Any = None
    _delivery_exit_window: deque[float]

    # ------------------------------------------------------------------ hooks
    def _extra_fields(self) -> dict[str, FieldSpec]:
        """Per-step fields stored with every episode, name -> (shape, dtype) (none here)."""
        return {}

    def _pre_step_extras(self, context: StepContext) -> dict[str, np.ndarray]:
        """Values of :meth:`_extra_fields` that need the envs' states before they step (OBL's
        fictitious transitions: a finished env resets inside ``env.step``)."""
        return {}

    def _step_extras(
        self, context: StepContext, infos: list[dict[str, Any]], next_obs: dict[str, np.ndarray]
    ) -> dict[str, np.ndarray]:
        """Values of :meth:`_extra_fields` for one vectorised step (after the env stepped);
        ``next_obs`` is each env's observation after the step (a finished env's last one)."""
        return {}

    def _env_actions(self, actions: np.ndarray, messages: dict[str, th.Tensor]) -> np.ndarray:
        """The actions the envs are sent for the chosen ``actions`` (here the same)."""
        return actions

    def _store_episode(self, episode: dict[str, np.ndarray]) -> None:
        """Put a finished episode in the episode buffer (DIAL also keeps it in its own)."""
        self._episode_buffer.add(episode)

    def _on_episodes_finished(self, n_finished: int) -> None:
        """After ``n_finished`` episodes were stored: the updates they call for (none here)."""

    def _env_states(self) -> Any:
        """The states the envs act in at this vectorised step (the channel protocol's batch), read
        from the envs once per step, before they step (the step's hooks all see these)."""
        assert self.env is not None
        if self._env_states_batch is None:
            self._env_states_batch = self.channel.states(self.env)
        return self._env_states_batch

    # ------------------------------------------------------------------ rollout
    def _rollout_step(self, callback: BaseCallback) -> bool:
        """Step every env once, store finished episodes and train on them; False to stop."""
        assert self.env is not None and self._last_obs is not None
        n_envs = self.env.num_envs
        if self._collector is None or self._collector.n_envs != n_envs:
            self._collector = self._episode_buffer.new_collector(n_envs)
            self._lstm_states = self.policy.initial_state(n_envs)
            self._last_episode_starts = np.ones(n_envs, dtype=bool)
        # both made with the collector
        assert self._lstm_states is not None and self._last_episode_starts is not None
        obs = self._last_obs
        self._env_states_batch = None
        state_before = reset_states(self._lstm_states, self._last_episode_starts)
        with th.no_grad():
            obs_tensor = cast(dict[str, th.Tensor], obs_as_tensor(obs, self.device))  # a dict for dict obs
            q_values, messages, state_after = self.policy.step(obs_tensor, state_before)
        if self.num_timesteps < self.learning_starts:
            actions = self._rng.integers(0, self.action_space.nvec, size=(n_envs, len(AGENTS)))
        else:
            actions = self._env_actions(self._select_actions(q_values), messages)
        context = StepContext(obs, state_before, state_after, q_values, messages, actions)
        extras = self._pre_step_extras(context)
        new_obs, rewards, dones, infos = self.env.step(actions)
        self.num_timesteps += n_envs
        self._update_info_buffer(infos, dones)
        truncated = np.array([info.get("TimeLimit.truncated", False) for info in infos])
        step = {f"obs/{a}": obs[a] for a in AGENTS}
        step.update(actions=actions, rewards=rewards, terminated=dones & ~truncated)
        step.update(extras)
        finished = np.flatnonzero(dones)
        next_obs = cast(dict[str, np.ndarray], new_obs)  # Dict observation space
        if len(finished):
            next_obs = {a: next_obs[a].copy() for a in AGENTS}
            for i in finished:
                for a in AGENTS:
                    next_obs[a][i] = infos[i]["terminal_observation"][a]
        step.update(self._step_extras(context, infos, next_obs))
        self._collector.add(step)
        for i in finished:
            episode = self._collector.finish(int(i), infos[i]["terminal_observation"])
            self._store_episode(episode)
            heard = self.channel.heard(episode[f"obs/{AGENTS[1]}"][1:])
            delivered = bool(heard.any())
            self._delivery_window.append(float(delivered))
            self._delivery_exit_window.append(float(delivered and bool(episode["terminated"].any())))
        self._episode_num += len(finished)
        self._last_obs = cast(dict[str, np.ndarray], new_obs)  # Dict observation space
        self._last_episode_starts = dones
        self._lstm_states = state_after
        if len(finished):
            self._on_episodes_finished(len(finished))
        # the callback comes last, so that a stop leaves every finished episode stored and trained on
        callback.update_locals(locals())
        return bool(callback.on_step())

    def learn(
        self: SelfRollout,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 100,
        tb_log_name: str = "run",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfRollout:
        """Train for ``total_timesteps`` env steps (summed over envs).

        Every call starts fresh episodes in the envs (an episode left unfinished by an earlier call
        is dropped): an env used for anything else in between, an evaluation say, cannot then
        feed the learner half an episode.

        :param log_interval: dump the logs every this many finished episodes.
        """
        if isinstance(total_timesteps, bool) or not isinstance(total_timesteps, int | np.integer):
            raise ValueError(f"total_timesteps must be an int, got {total_timesteps!r}")
        if total_timesteps < 0:
            raise ValueError(f"total_timesteps must be >= 0, got {total_timesteps}")
        threads = th.get_num_threads()
        if self.n_threads is not None:
            th.set_num_threads(self.n_threads)
        try:
            self._last_obs = None  # SB3's _setup_learn resets the envs
            self._collector = None
            total_timesteps, callback = self._setup_learn(
                total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
            )
            if reset_num_timesteps:
                self._delivery_window.clear()
                self._delivery_exit_window.clear()
            callback.on_training_start(locals(), globals())
            last_logged = self._episode_num
            while self.num_timesteps < total_timesteps:
                if not self._rollout_step(callback):
                    break
                self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
                if log_interval and self._episode_num - last_logged >= log_interval:
                    last_logged = self._episode_num
                    self._dump_logs()
            callback.on_training_end()
        finally:
            th.set_num_threads(threads)
        return self

    def _dump_logs(self) -> None:
        elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / elapsed)
        self.logger.record("time/episodes", self._episode_num, exclude="tensorboard")
        if self.ep_info_buffer:
            self.logger.record("rollout/ep_rew_mean", safe_mean([ep["r"] for ep in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([ep["l"] for ep in self.ep_info_buffer]))
        if self._delivery_window:
            self.logger.record("rollout/delivery_rate", float(np.mean(self._delivery_window)))
            # episodes in which the receiver heard a token and that then ended before the time
            # limit (by an exit, on PBMaze): what utilization needs
            self.logger.record("rollout/delivery_exit_rate", float(np.mean(self._delivery_exit_window)))
        self.logger.record("rollout/exploration_rate", self.exploration_rate)
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)
