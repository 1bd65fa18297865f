"""The recurrent multi-agent Q-learning base that IQL, OBL, CTDL, DIAL and CTDUL extend.

Subclasses change the learner through a few hooks rather than by copying the loop:

- :meth:`_extra_fields` registers per-step fields stored with each episode (``mi_table``, ...);
- :meth:`_step_extras` fills them at rollout time, from the env's ``info`` or its state;
- :meth:`_exploit_actions` is the policy the behaviour mixes with epsilon-uniform play
  (Boltzmann here, greedy in IQL);
- :meth:`_rewards` shapes the stored task reward at training time (``beta * mi`` in CTDL);
- :meth:`_target_outputs` is what the target network says of each stored step (cached per
  episode until the next target copy), :meth:`_td_targets` turns it into the TD targets
  (double-Q here, fictitious in OBL);
- :meth:`_extra_losses` adds losses (the MI loss of CTDL, DIAL's loss).

Replay ratio: the paper updates once per environment step, which on a 2-core machine costs hours
per seed. Here ``gradient_steps`` updates are done every ``train_freq`` *finished episodes* (SB3's
names, counted in episodes over all ``n_envs`` environments stepped in lockstep). The default, one
update of 32 episodes every 2 episodes, runs IQL at about 1 000 env steps/s on one core, 1.7x one
update per episode, and CTDL still discovers the SPBMaze booth within 240-540 episodes (220-280
at one per episode); ``docs/benchmarks.md`` has the figures.
"""

from __future__ import annotations

import io
import json
import pathlib
import pickle
import sys
import time
import zipfile
from collections import defaultdict, deque
from typing import Any, NamedTuple, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import obs_as_tensor, polyak_update, safe_mean

from sb3_ctd.belief import sample_categorical
from sb3_ctd.common.buffers import EpisodeBatch, EpisodeReplayBuffer, FieldSpec
from sb3_ctd.common.policies import AGENTS, CNetOutput, LSTMStates, MlpLstmPolicy
from sb3_ctd.envs.config import PBMazeConfig
from sb3_ctd.envs.core import N_ACTIONS, Maze
from sb3_ctd.mi import mutual_information_torch

SelfAlgorithm = TypeVar("SelfAlgorithm", bound="RecurrentMultiAgentAlgorithm")


class StepContext(NamedTuple):
    """What the learner knew when it chose the joint action of one vectorised step."""

    observations: dict[str, np.ndarray]  # agent -> (n_envs, obs_dim)
    state_before: LSTMStates  # recurrent state before reading these observations
    state_after: LSTMStates  # recurrent state after reading them (the Q-values' state)
    q_values: dict[str, th.Tensor]  # agent -> (n_envs, n_actions)
    actions: np.ndarray  # (n_envs, 2)


def masked_mean(values: th.Tensor, mask: th.Tensor) -> th.Tensor:
    mask = mask.to(values.dtype)
    return (values * mask).sum() / mask.sum().clamp_min(1.0)


def n_step_returns(
    rewards: th.Tensor, dones: th.Tensor, next_values: th.Tensor, gamma: float, n_steps: int
) -> th.Tensor:
    """``G_t = sum_{i<n} gamma^i r_{t+i} + gamma^n V(o_{t+n})``, cut at the episode's end, ``(B, T)``.

    ``next_values[:, t]`` is ``V(o_{t+1})``; ``dones[:, t]`` says step t ended the episode (every
    stored episode ends with one, so steps past it, padding included, never enter a sum). The
    sums are one banded matrix product rather than a loop over ``n_steps`` (a loop of 20 cost
    IQL 13% of its env steps/s).
    """
    horizon = rewards.shape[1]
    done = dones.to(rewards.dtype)
    ended = th.cumsum(done, 1)  # episode ends at or before t
    rewards = rewards * (ended - done == 0)  # nothing after the end enters a sum
    steps = th.arange(horizon, device=rewards.device)
    lag = steps[:, None] - steps[None, :]  # [i, t] = i - t
    in_window = (lag >= 0) & (lag < n_steps)
    weights = th.where(in_window, gamma ** lag.clamp_min(0).to(rewards.dtype), 0.0)
    returns = rewards @ weights
    last = (steps + n_steps - 1).clamp_max(horizon - 1).expand_as(rewards)  # the window's last step
    alive = (ended.gather(1, last) - (ended - done) == 0).to(rewards.dtype)  # no end in the window
    return returns + alive * gamma**n_steps * next_values.gather(1, last)


def reset_states(state: LSTMStates, episode_start: np.ndarray) -> LSTMStates:
    """Zero the recurrent state of the envs whose episode starts now."""
    keep = th.as_tensor(~np.asarray(episode_start, dtype=bool), dtype=state.h.dtype, device=state.h.device)
    keep = keep.view(1, -1, 1)
    return LSTMStates(state.h * keep, state.c * keep)


class RecurrentMultiAgentAlgorithm(BaseAlgorithm):
    """Recurrent Q-learning for the two PBMaze agents, with episode replay and target networks.

    :param policy: ``"MlpLstmPolicy"`` (the C-Net) or a subclass of :class:`MlpLstmPolicy`.
    :param env: a PBMaze env (``gym.make("sb3_ctd/SPBMaze-v0")``, a wrapper of one, or a VecEnv of them).
    :param learning_rate: Adam's learning rate (the paper: 1e-4).
    :param buffer_size: replay capacity in transitions (whole episodes are stored).
    :param learning_starts: uniformly random joint actions for this many env steps first.
    :param batch_size: episodes per gradient update.
    :param gamma: discount factor.
    :param n_steps: length of the TD targets' reward sums (SB3's name; R2D2 uses 5, the paper 1).
        Longer sums carry the exit's reward back without leaning on bootstrapped values that the
        max inflates; with an epsilon-greedy behaviour they are biased towards its values.
    :param target_update_interval: copy the online networks to the targets every this many updates.
    :param train_freq: update every this many finished episodes (over all envs); an int, or SB3's
        ``(n, "episode")``.
    :param gradient_steps: gradient updates each time (the replay ratio is
        ``gradient_steps / train_freq`` updates of ``batch_size`` episodes per new episode).
    :param temperature: Boltzmann temperature of the policy's distribution.
    :param exploration_initial_eps: after the ``learning_starts`` steps of random play, each agent
        acts uniformly at random with probability epsilon, starting here, and otherwise follows
        :meth:`_exploit_actions`. 0 (the default) keeps the behaviour policy pure.
    :param exploration_final_eps: the floor of epsilon.
    :param exploration_decay: epsilon falls by this much per env step.
    :param max_grad_norm: gradient clipping.
    :param beta: weight of the MI reward ``beta * I(A^1; O^2)`` (uniform p(a)) added to every reward.
    :param kappa: weight of the MI loss ``-kappa * I(A^1; O^2; pi_theta)`` on the sender, with
        ``pi_theta`` its policy (softmax of Q over the temperature), differentiated through Q.
    :param alpha: weight of an entropy bonus on the sender's policy (with the MI loss).

    ``beta = kappa = 0`` (the default) is plain recurrent Q-learning; CTDL sets them on OBL, and
    ``IQL(beta=2, kappa=1)`` is the paper's IQL + MI ablation.
    """

    policy_aliases = {"MlpLstmPolicy": MlpLstmPolicy}
    policy: MlpLstmPolicy
    replay_buffer: EpisodeReplayBuffer

    def __init__(
        self,
        policy: str | type[MlpLstmPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 1e-4,
        buffer_size: int = 10_000,
        learning_starts: int = 1000,
        batch_size: int = 32,
        gamma: float = 0.99,
        n_steps: int = 1,
        target_update_interval: int = 100,
        train_freq: int | tuple[int, str] = 2,
        gradient_steps: int = 1,
        temperature: float = 1.0,
        exploration_initial_eps: float = 0.0,
        exploration_final_eps: float = 0.0,
        exploration_decay: float = 0.0,
        max_grad_norm: float = 10.0,
        beta: float = 0.0,
        kappa: float = 0.0,
        alpha: float = 0.0,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        super().__init__(
            policy,
            env,
            learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            supported_action_spaces=(spaces.MultiDiscrete,),
        )
        _check_positive(
            buffer_size=buffer_size,
            batch_size=batch_size,
            target_update_interval=target_update_interval,
            n_steps=n_steps,
        )
        train_freq = _episodes(train_freq)
        if gradient_steps < 0 or learning_starts < 0:
            raise ValueError("gradient_steps and learning_starts must be >= 0")
        if temperature <= 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        for name, eps in (
            ("exploration_initial_eps", exploration_initial_eps),
            ("exploration_final_eps", exploration_final_eps),
        ):
            if not 0.0 <= eps <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {eps}")
        if exploration_decay < 0:
            raise ValueError(f"exploration_decay must be >= 0, got {exploration_decay}")
        for name, coef in (("beta", beta), ("kappa", kappa), ("alpha", alpha)):
            if not np.isfinite(coef) or coef < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {coef}")
        self.beta, self.kappa, self.alpha = float(beta), float(kappa), float(alpha)
        self.buffer_size = buffer_size
        self.learning_starts = learning_starts
        self.batch_size = batch_size
        self.gamma = gamma
        self.n_steps = n_steps
        self.target_update_interval = target_update_interval
        self.train_freq = train_freq
        self.gradient_steps = gradient_steps
        self._episodes_since_train = 0
        self.temperature = temperature
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_decay = exploration_decay
        self.max_grad_norm = max_grad_norm
        self.maze_config: PBMazeConfig | None = self._env_config() if self.env is not None else None
        self._algorithm = type(self).__name__  # saved with the model: load() checks it
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ set-up
    def _env_config(self) -> PBMazeConfig:
        assert self.env is not None
        try:
            config = self.env.get_attr("config", indices=0)[0]
        except AttributeError:
            config = None
        if not isinstance(config, PBMazeConfig):
            raise ValueError(
                f"{type(self).__name__} needs a PBMaze environment (an env with a PBMazeConfig `config`), "
                f"e.g. gym.make('sb3_ctd/SPBMaze-v0')"
            )
        return config

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)  # also the learner's own generator (exploration, replay)
        if self.env is not None:
            self.maze_config = self._env_config()
        if self.maze_config is None:
            raise ValueError("no PBMaze config: pass an env")
        self.maze = Maze.from_config(self.maze_config)
        obs_dims = {a: int(np.prod(self.observation_space[a].shape)) for a in AGENTS}
        self.replay_buffer = EpisodeReplayBuffer(
            self.buffer_size, self.maze_config.episode_limit, obs_dims, self._extra_fields(), self.device
        )
        kwargs = {"temperature": self.temperature, **self.policy_kwargs}
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **kwargs)
        self.policy = self.policy.to(self.device)
        self._collector = None
        self._lstm_states: LSTMStates | None = None
        self._delivery_window: deque[float] = deque(maxlen=self._stats_window_size)

    def set_random_seed(self, seed: int | None = None) -> None:
        """Seed SB3's generators and the learner's own (exploration, replay sampling, fictitious draws)."""
        super().set_random_seed(seed)
        self._rng = np.random.default_rng(seed)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "maze", "_collector", "_lstm_states", "_episode_flags"]

    # ------------------------------------------------------------------ hooks
    def _extra_fields(self) -> dict[str, FieldSpec]:
        """Per-step fields stored with every episode, name -> (shape, dtype).

        The MI of the state acted in and its ``p(token | sender action)`` table are always stored
        (the MI reward and loss need them, and they are 22 numbers a step).
        """
        return {"mi": ((), np.dtype(np.float32)), "mi_table": ((N_ACTIONS, 3), np.dtype(np.float32))}

    def _pre_step_extras(self, context: StepContext) -> dict[str, np.ndarray]:
        """Values of :meth:`_extra_fields` that need the envs' states before they step (OBL's
        fictitious transitions: a finished env resets inside ``env.step``)."""
        return {}

    def _step_extras(self, context: StepContext, infos: list[dict[str, Any]]) -> dict[str, np.ndarray]:
        """Values of :meth:`_extra_fields` for one vectorised step (after the env stepped)."""
        return {
            "mi": np.array([info["mi"] for info in infos]),
            "mi_table": np.stack([info["mi_table"] for info in infos]),
        }

    @property
    def exploration_rate(self) -> float:
        """Epsilon now: linear decay per env step after the random warm-up, down to the floor."""
        steps = max(0, self.num_timesteps - self.learning_starts)
        return max(self.exploration_final_eps, self.exploration_initial_eps - self.exploration_decay * steps)

    def _exploit_actions(self, q_values: dict[str, th.Tensor]) -> np.ndarray:
        """The policy the behaviour follows when it does not explore: softmax(Q / temperature)."""
        probs = th.stack([self.policy.probabilities(q_values[a]) for a in AGENTS], dim=1)
        return sample_categorical(probs.cpu().numpy(), self._rng)

    def _select_actions(self, q_values: dict[str, th.Tensor]) -> np.ndarray:
        """Behaviour policy: :meth:`_exploit_actions`, each agent's action replaced by a uniform one
        with probability :attr:`exploration_rate` (no draws at all when it is 0)."""
        actions = self._exploit_actions(q_values)
        epsilon = self.exploration_rate
        if epsilon == 0.0:
            return actions
        explore = self._rng.random(actions.shape) < epsilon
        random_actions = self._rng.integers(0, self.action_space.nvec, size=actions.shape)
        return np.where(explore, random_actions, actions)

    def _rewards(self, batch: EpisodeBatch) -> th.Tensor:
        """The training reward of each stored step: the env's reward plus the MI reward."""
        return batch.rewards + self.beta * batch.extras["mi"]

    def _target_outputs(self, batch: EpisodeBatch, agent_index: int) -> th.Tensor:
        """What the target network says of each stored step, ``(B, T, ...)``: here the target
        Q-values of ``o_{t+1}``, ``(B, T, n_actions)``.

        It must depend on the stored episode and the target network only: the learner caches it
        per episode until the next target copy (:meth:`EpisodeReplayBuffer.cached`).
        """
        agent = AGENTS[agent_index]
        q_target = self.policy.q_net_target[agent](batch.observations[agent].transpose(0, 1)).q_values
        return q_target.transpose(0, 1)[:, 1:]

    def _td_targets(
        self, batch: EpisodeBatch, agent_index: int, q_online: th.Tensor, target_outputs: th.Tensor
    ) -> th.Tensor:
        """Double-Q targets ``r_t + gamma * Qhat(o_{t+1}, argmax_a Q(o_{t+1}, a))``, ``(B, T)``, or
        their ``n_steps`` version (:func:`n_step_returns`).

        The time limit counts as terminal: the limit is part of the task and the recurrent agents
        can count steps, so bootstrapping past it would value steps that cannot happen.
        """
        best = q_online[:, 1:].argmax(-1, keepdim=True)
        next_value = target_outputs.gather(-1, best).squeeze(-1)
        return n_step_returns(self._rewards(batch), batch.dones, next_value, self.gamma, self.n_steps)

    def _extra_losses(
        self, batch: EpisodeBatch, agent_index: int, output: CNetOutput
    ) -> dict[str, th.Tensor]:
        """Losses added to agent ``agent_index``'s TD loss; ``output`` is its online unroll (batch-first).

        Here: the sender's MI loss (and entropy bonus), from the stored ``mi_table`` of each state
        and the sender's current policy at that step.
        """
        if agent_index != 0 or (self.kappa == 0 and self.alpha == 0):
            return {}
        policy = self.policy.probabilities(output.q_values[:, :-1])
        losses = {}
        if self.kappa:
            mi = mutual_information_torch(batch.extras["mi_table"], policy)
            losses["mi_loss"] = -self.kappa * masked_mean(mi, batch.mask)
        if self.alpha:
            entropy = -(policy * th.log(policy.clamp_min(1e-12))).sum(-1)
            losses["entropy_loss"] = -self.alpha * masked_mean(entropy, batch.mask)
        return losses

    # ------------------------------------------------------------------ training
    def train(self, gradient_steps: int, batch_size: int) -> None:
        """``gradient_steps`` updates of both agents on episodes sampled from the replay."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        logs: dict[str, list[float]] = defaultdict(list)
        for _ in range(gradient_steps):
            batch = self.replay_buffer.sample(batch_size, self._rng)
            target_version = self._n_updates // self.target_update_interval  # target copies so far
            loss = th.zeros((), device=self.device)
            for k, agent in enumerate(AGENTS):
                out = self.policy.q_net[agent](batch.observations[agent].transpose(0, 1))
                out = CNetOutput(
                    out.q_values.transpose(0, 1),
                    out.message.transpose(0, 1),
                    out.state,
                    out.features.transpose(0, 1),
                )
                q_taken = out.q_values[:, :-1].gather(-1, batch.actions[..., k : k + 1]).squeeze(-1)
                with th.no_grad():
                    target_outputs = self.replay_buffer.cached(
                        f"target/{agent}", batch, target_version, lambda b, k=k: self._target_outputs(b, k)
                    )
                    targets = self._td_targets(batch, k, out.q_values.detach(), target_outputs)
                td_loss = 0.5 * masked_mean((q_taken - targets) ** 2, batch.mask)
                logs[f"{agent}_td_loss"].append(td_loss.item())
                loss = loss + td_loss
                for name, extra in self._extra_losses(batch, k, out).items():
                    logs[f"{agent}_{name}"].append(extra.item())
                    loss = loss + extra
            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.q_net.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
            self._n_updates += 1
            if self._n_updates % self.target_update_interval == 0:
                polyak_update(self.policy.q_net.parameters(), self.policy.q_net_target.parameters(), 1.0)
            logs["loss"].append(loss.item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in logs.items():
            self.logger.record(f"train/{name}", float(np.mean(values)))

    # ------------------------------------------------------------------ rollout
    def _rollout_step(self, callback: BaseCallback) -> tuple[bool, int]:
        """Step every env once; store finished episodes. Returns (continue, episodes finished)."""
        assert self.env is not None and self._last_obs is not None
        n_envs = self.env.num_envs
        if self._collector is None or self._collector.n_envs != n_envs:
            self._collector = self.replay_buffer.new_collector(n_envs)
            self._lstm_states = self.policy.initial_state(n_envs)
            self._last_episode_starts = np.ones(n_envs, dtype=bool)
            self._episode_flags = np.zeros(n_envs, dtype=bool)
        obs = self._last_obs
        state_before = reset_states(self._lstm_states, self._last_episode_starts)
        with th.no_grad():
            q_values, _, state_after = self.policy.step(obs_as_tensor(obs, self.device), state_before)
        if self.num_timesteps < self.learning_starts:
            actions = self._rng.integers(0, self.action_space.nvec, size=(n_envs, len(AGENTS)))
        else:
            actions = self._select_actions(q_values)
        context = StepContext(obs, state_before, state_after, q_values, actions)
        extras = self._pre_step_extras(context)
        new_obs, rewards, dones, infos = self.env.step(actions)
        self.num_timesteps += n_envs
        self._update_info_buffer(infos, dones)
        truncated = np.array([info.get("TimeLimit.truncated", False) for info in infos])
        self._episode_flags |= np.array([bool(info.get("message_delivered", False)) for info in infos])
        step = {f"obs/{a}": obs[a] for a in AGENTS}
        step.update(actions=actions, rewards=rewards, terminated=dones & ~truncated)
        step.update(extras)
        step.update(self._step_extras(context, infos))
        self._collector.add(step)
        finished = np.flatnonzero(dones)
        for i in finished:
            self.replay_buffer.add(self._collector.finish(int(i), infos[i]["terminal_observation"]))
            self._delivery_window.append(float(self._episode_flags[i]))
            self._episode_flags[i] = False
        self._episode_num += len(finished)
        self._last_obs = new_obs
        self._last_episode_starts = dones
        self._lstm_states = state_after
        # the callback comes last, so that a stop leaves every finished episode stored
        callback.update_locals(locals())
        if not callback.on_step():
            return False, len(finished)
        return True, len(finished)

    def learn(
        self: SelfAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 100,
        tb_log_name: str = "run",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfAlgorithm:
        """Train for ``total_timesteps`` env steps (summed over envs).

        :param log_interval: dump the logs every this many finished episodes.
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        if reset_num_timesteps or self._collector is None:
            self._collector = None
        if reset_num_timesteps:
            self._delivery_window.clear()
        callback.on_training_start(locals(), globals())
        last_logged = self._episode_num
        while self.num_timesteps < total_timesteps:
            keep_going, n_finished = self._rollout_step(callback)
            if not keep_going:
                break
            self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
            if n_finished and self.num_timesteps >= self.learning_starts and self.gradient_steps > 0:
                self._episodes_since_train += n_finished
                rounds, self._episodes_since_train = divmod(self._episodes_since_train, self.train_freq)
                if rounds:
                    self.train(self.gradient_steps * rounds, self.batch_size)
            if log_interval and self._episode_num - last_logged >= log_interval:
                last_logged = self._episode_num
                self._dump_logs()
        callback.on_training_end()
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
        self.logger.record("rollout/exploration_rate", self.exploration_rate)
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.dump(step=self.num_timesteps)

    # ------------------------------------------------------------------ persistence
    def set_parameters(
        self, load_path_or_dict, exact_match: bool = True, device: th.device | str = "auto"
    ) -> None:
        """SB3's ``set_parameters``; also forgets the replay's cached target outputs."""
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)
        self.replay_buffer.clear_cache()

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Pickle the episode replay (SB3's off-policy convention), e.g. to resume training."""
        save_to_pkl(path, self.replay_buffer, self.verbose)

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """SB3's ``load_replay_buffer``; a file that is not a replay of this model (truncated,
        corrupt, another kind of pickle) is a ``ValueError`` naming it."""
        try:
            buffer = load_from_pkl(path, self.verbose)
        except OSError:
            raise  # a missing or unreadable file names itself
        except Exception as error:  # unpickling bytes that are no pickle fails in many ways
            raise ValueError(f"{path}: not a readable replay buffer file ({error!r})") from error
        if not isinstance(buffer, EpisodeReplayBuffer) or buffer.fields != self.replay_buffer.fields:
            raise ValueError(f"{path}: not an episode replay of this model (fields differ)")
        self.replay_buffer = buffer

    @classmethod
    def load(
        cls: type[SelfAlgorithm],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        **kwargs,
    ) -> SelfAlgorithm:
        """SB3's ``load`` with clear errors for a corrupt file or one of another algorithm."""
        saved = _saved_algorithm(path)
        if saved is not None and saved != cls.__name__:
            raise ValueError(f"{path}: a {saved} model, not a {cls.__name__} model")
        try:
            model = super().load(path, env=env, **kwargs)
        except (zipfile.BadZipFile, EOFError, KeyError, pickle.UnpicklingError) as error:
            raise ValueError(f"{path}: not a readable sb3-ctd model file ({error})") from error
        except ValueError as error:
            raise ValueError(f"{path}: cannot load this model here: {error}") from error
        saved = model.__dict__.get("_algorithm")
        if saved != cls.__name__:
            raise ValueError(f"{path}: a {saved or 'non-sb3-ctd'} model, not a {cls.__name__} model")
        return model


def read_saved_data(path: str | pathlib.Path) -> dict[str, Any]:
    """The JSON ``data`` of an SB3 model zip, read without building anything. Raises the zip's or
    the JSON's own error (``OSError``, ``zipfile.BadZipFile``, ``KeyError``, ``ValueError``)."""
    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    if not isinstance(data, dict):
        raise ValueError("its data is not a JSON object")
    return data


def _saved_algorithm(path: str | pathlib.Path | io.BufferedIOBase) -> str | None:
    """The algorithm class recorded in a model file (read before SB3 builds anything); for an SB3
    file without one, the algorithm its policy's module names (``stable_baselines3.dqn.policies``:
    ``DQN``), else ``"non-sb3-ctd"``; None when ``path`` is not a file path or not a readable zip
    (SB3's own load then reports it)."""
    if not isinstance(path, str | pathlib.Path):
        return None
    try:
        data = read_saved_data(path)
    except (OSError, zipfile.BadZipFile, KeyError, ValueError):
        return None
    name = data.get("_algorithm")
    if isinstance(name, str):
        return name
    policy = data.get("policy_class")
    parts = str(policy.get("__module__", "")).split(".") if isinstance(policy, dict) else []
    # SB3 and sb3-contrib keep each algorithm's policies in <package>.<algorithm>.policies
    if len(parts) == 3 and parts[2] == "policies" and parts[1] != "common":
        return parts[1].upper()
    return "non-sb3-ctd"


def _check_positive(**values: int) -> None:
    for name, value in values.items():
        if value <= 0:
            raise ValueError(f"{name} must be > 0, got {value}")


def _episodes(train_freq: int | tuple[int, str]) -> int:
    """``train_freq`` as a number of episodes: these learners update on whole episodes only."""
    if isinstance(train_freq, tuple | list):
        if len(train_freq) != 2 or train_freq[1] != "episode":
            raise ValueError(f"train_freq must be an int or (n, 'episode'), got {train_freq!r}")
        train_freq = train_freq[0]
    if isinstance(train_freq, bool) or not isinstance(train_freq, int | np.integer) or train_freq <= 0:
        raise ValueError(f"train_freq must be a positive number of episodes, got {train_freq!r}")
    return int(train_freq)
