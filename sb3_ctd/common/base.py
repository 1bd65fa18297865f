"""The recurrent multi-agent learner base that every learner of the package extends.

:class:`RecurrentMultiAgentAlgorithm` adds to the episode loop
(:class:`~sb3_ctd.common.rollout.EpisodeRolloutAlgorithm`) the C-Net policy, the env's channel
protocol the learner reads (:mod:`sb3_ctd.channel.protocol`), the buffer its updates sample
(:meth:`_make_episode_buffer`: a replay in the
Q-learners, :class:`~sb3_ctd.common.q_learning.RecurrentQAlgorithm`; an on-policy batch in MAA2C)
and the update. Each gradient update is one *joint* update of all agents: every agent's online
network is unrolled over the sampled episodes first, then one loss hook sees all of their outputs
at once (:meth:`_losses`), so that a learner coupling the agents (a mixer over both agents'
Q-values, a message from one agent's network fed into the other's) overrides one method, not the
loop. :meth:`_rewards` is the training reward of each stored step. The optimizer, the gradient
clipping and the target copies cover every module the policy lists in
:meth:`MlpLstmPolicy.target_pairs`.
"""

from __future__ import annotations

import dataclasses
from collections import defaultdict, deque
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.vec_env import VecEnv

from sb3_ctd.channel.protocol import AGENTS, ChannelProtocol, channel_of
from sb3_ctd.common.buffers import (
    EpisodeBatch,
    EpisodeCollector,
    EpisodeReplayBuffer,
    observed_steps,
)
from sb3_ctd.common.cnet import CNetOutput, LSTMStates, batch_first
from sb3_ctd.common.docs import with_inherited_parameters
from sb3_ctd.common.exploration import HeldExploration
from sb3_ctd.common.policies import MlpLstmPolicy
from sb3_ctd.common.rollout import EpisodeRolloutAlgorithm
from sb3_ctd.common.validation import check_learner_arguments
from sb3_ctd.version import __version__

SelfAlgorithm = TypeVar("SelfAlgorithm", bound="RecurrentMultiAgentAlgorithm")


class RecurrentMultiAgentAlgorithm(EpisodeRolloutAlgorithm):
    """Recurrent learning for the two agents of a cheap-talk env: whole episodes collected in
    lockstep, target networks and one joint update of all agents.

    The learner reads the env through its channel protocol only (:attr:`channel`); a learner that
    needs one of the protocol's capabilities (:attr:`required_capabilities`) refuses an env that
    lacks it when it is built.

    :param policy: ``"MlpLstmPolicy"`` (the C-Net) or a subclass of :class:`MlpLstmPolicy`.
    :param env: a cheap-talk env with a channel protocol (``gym.make("sb3_ctd/SPBMaze-v0")``, a
        wrapper of one, or a VecEnv of envs of one task).
    :param learning_rate: Adam's learning rate (the paper: 1e-4), or a schedule of the progress.
    :param final_learning_rate: None (the default): ``learning_rate`` throughout. A number: a step
        schedule counted in env steps rather than in the progress of one ``learn`` call, so that it
        does not depend on the budget: ``learning_rate`` (a number) for ``learning_rate_steps`` env
        steps after the ``learning_starts`` steps of random play, then this.
    :param learning_rate_steps: env steps after the warm-up at ``learning_rate`` (with
        ``final_learning_rate``).
    :param learning_starts: uniformly random joint actions for this many env steps first.
    :param batch_size: episodes per gradient update.
    :param gamma: discount factor, in [0, 1].
    :param n_steps: length of the TD targets' reward sums (SB3's name; R2D2 uses 5, the paper 1).
        Longer sums carry the exit's reward back without leaning on bootstrapped values that the
        max inflates; with an epsilon-greedy behaviour they are biased towards its values.
    :param target_update_interval: copy the online networks to the targets every this many updates.
    :param gradient_steps: gradient updates each time (the replay ratio is
        ``gradient_steps / train_freq`` updates of ``batch_size`` episodes per new episode).
    :param temperature: Boltzmann temperature of the policy's distribution (softmax of Q over it);
        the one source of the temperature (``policy_kwargs`` may not set it).
    :param exploration_initial_eps: after the ``learning_starts`` steps of random play, each agent
        acts uniformly at random with probability epsilon, starting here, and otherwise follows
        :meth:`_exploit_actions`. 0 (the default) keeps the behaviour policy pure.
    :param exploration_final_eps: the floor of epsilon.
    :param exploration_decay: epsilon falls by this much per env step.
    :param exploration_repeat: None (the default): each exploratory action lasts one step. A number
        ``mu > 1``: temporally-extended epsilon-greedy (Dabney et al., 2021): an exploratory action
        is held for ``n ~ Zeta(mu)`` steps (``P(n) ~ n^-mu``; the paper's ``mu = 2``), so
        exploration also walks several cells in one direction, which single-step epsilon almost
        never does (three steps one way at epsilon 0.3 over 7 actions: about 1 in 10^4).
    :param max_grad_norm: gradient clipping of all trained parameters together.
    :param n_threads: torch intra-op threads while :meth:`learn` runs (restored afterwards). These
        networks are small: on a CPU one thread is several times faster than torch's default of one
        per core, whose threads contend. None leaves torch's setting alone.
    :param stats_window_size: episodes in the rolling ``rollout/`` statistics.
    :param tensorboard_log: TensorBoard log folder (None: none).
    :param policy_kwargs: extra arguments of the policy (``lstm_hidden_size``, ``hidden_size``, ...).
    :param verbose: 0 silent, 1 SB3's training logs on stdout.
    :param seed: seed of torch, the envs and the learner's own generator (exploration, replay, belief).
    :param device: torch device ("auto": CUDA if available).
    """

    policy_aliases = {"MlpLstmPolicy": MlpLstmPolicy}
    #: whether a loss of this learner trains the policy's optional MI value heads (``mi_value_head``)
    trains_mi_value_head: ClassVar[bool] = False
    #: the channel protocol's capabilities this learner needs of its env
    required_capabilities: ClassVar[tuple[str, ...]] = ()
    channel: ChannelProtocol
    policy: MlpLstmPolicy
    policy_class: type[MlpLstmPolicy]
    # the spaces SB3 checks in __init__ (and MlpLstmPolicy checks again)
    observation_space: spaces.Dict
    action_space: spaces.MultiDiscrete
    _last_obs: dict[str, np.ndarray] | None
    _collector: EpisodeCollector | None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.__doc__ = with_inherited_parameters(cls, RecurrentMultiAgentAlgorithm)

    def __init__(
        self,
        policy: str | type[MlpLstmPolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 1e-4,
        final_learning_rate: float | None = None,
        learning_rate_steps: int = 0,
        learning_starts: int = 1000,
        batch_size: int = 32,
        gamma: float = 0.99,
        n_steps: int = 1,
        target_update_interval: int = 100,
        gradient_steps: int = 1,
        temperature: float = 1.0,
        exploration_initial_eps: float = 0.0,
        exploration_final_eps: float = 0.0,
        exploration_decay: float = 0.0,
        exploration_repeat: float | None = None,
        max_grad_norm: float = 10.0,
        n_threads: int | None = 1,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if policy_kwargs and "temperature" in policy_kwargs:
            raise ValueError("set the temperature as the algorithm's `temperature`, not in policy_kwargs")
        if env is None and _init_setup_model:
            name = type(self).__name__
            raise ValueError(f"{name} needs an env (load a saved model with {name}.load)")
        if env is not None:
            env = maybe_make_env(env, verbose)
            self._check_channel(env)  # before SB3's own checks of the spaces: one clear line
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
        check_learner_arguments(
            batch_size=batch_size,
            target_update_interval=target_update_interval,
            n_steps=n_steps,
            gradient_steps=gradient_steps,
            learning_starts=learning_starts,
            temperature=temperature,
            gamma=gamma,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
            exploration_decay=exploration_decay,
            exploration_repeat=exploration_repeat,
            max_grad_norm=max_grad_norm,
            learning_rate=learning_rate,
            final_learning_rate=final_learning_rate,
            learning_rate_steps=learning_rate_steps,
            n_threads=n_threads,
        )
        self.final_learning_rate = final_learning_rate
        self.learning_rate_steps = learning_rate_steps
        self.learning_starts = learning_starts
        self.batch_size = batch_size
        self.gamma = gamma
        self.n_steps = n_steps
        self.target_update_interval = target_update_interval
        self.gradient_steps = gradient_steps
        self.temperature = temperature
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_decay = exploration_decay
        self.exploration_repeat = exploration_repeat
        self.max_grad_norm = max_grad_norm
        self.n_threads = n_threads
        self.env_identity: Any = None
        self._algorithm = type(self).__name__  # saved with the model: load() checks it
        if _init_setup_model:  # (a loaded model keeps the version that saved it until set up)
            self.sb3_ctd_version = __version__
            self._setup_model()

    # ------------------------------------------------------------------ set-up
    def _required_capabilities(self) -> tuple[str, ...]:
        """The capabilities this learner's settings need (:attr:`required_capabilities` here)."""
        return self.required_capabilities

    def _check_channel(self, env: Any) -> None:
        """Refuse, in one line, an env that is not a cheap-talk env (before SB3's checks)."""
        channel_of(env, type(self).__name__)

    def _env_channel(self, env: VecEnv | None = None) -> ChannelProtocol:
        """The channel protocol of ``env`` (default: the model's env), refused unless its envs are
        of the model's task and offer the capabilities this learner needs."""
        env = self.env if env is None else env
        assert env is not None
        name = type(self).__name__
        channel = channel_of(env, name, self.env_identity)
        channel.require(name, *self._required_capabilities())
        return channel

    @property
    def saved_version(self) -> str:
        """The sb3-ctd version that saved this model (this one for a new model); models of 0.1
        recorded none. Read it before :meth:`_setup_model`, which records this version."""
        return str(self.__dict__.get("sb3_ctd_version", "0.1.0"))

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        if "_rng" not in self.__dict__:  # load() restored the generator: the run goes on, not over
            self.set_random_seed(self.seed)  # also the learner's own generator (exploration, replay)
        if "maze_config" in self.__dict__:  # saved by version 0.1, before the channel protocol
            self.env_identity = self.__dict__.pop("maze_config")
        self.sb3_ctd_version = __version__  # saved with the model (set up by this version)
        if self.env is not None:
            self.channel = self._env_channel()
            self.env_identity = self.channel.identity
        elif "channel_shape" in self.__dict__:  # saved with the model
            self.channel = cast(ChannelProtocol, self.__dict__["channel_shape"])
        else:  # a 0.1 model loaded without an env: its task's layout (token last, hints last)
            n_actions = tuple(int(n) for n in self.action_space.nvec)
            self.channel = ChannelProtocol(
                n_actions=cast(tuple[int, int], n_actions),
                message_actions=(n_actions[0] - 2, n_actions[0] - 1),
                token_index=int(self.observation_space[AGENTS[1]].shape[0]) - 1,  # type: ignore[index]
                token_values=(0.0, -1.0, 1.0),
                episode_limit=int(self.env_identity.episode_limit),
                identity=self.env_identity,
            )
        # saved with the model: the protocol's shape, without the env's capabilities
        self.channel_shape = dataclasses.replace(
            self.channel,
            stack=None,
            mi=None,
            belief=None,
            simulator=None,
            global_state=None,
            listener_key=None,
        )
        self._complete_policy_kwargs()
        # Space.shape is Optional; the agents' spaces have one
        obs_dims = {a: int(np.prod(cast(tuple[int, ...], self.observation_space[a].shape))) for a in AGENTS}
        setattr(self, self.episode_buffer_attribute, self._make_episode_buffer(obs_dims))
        kwargs = {
            **self.policy_kwargs,
            "temperature": self.temperature,
            "message_actions": self.channel.message_actions,
        }
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **kwargs)
        self.policy = self.policy.to(self.device)
        if self.policy.mi_value_head and not self.trains_mi_value_head:
            raise ValueError(
                f"{type(self).__name__} has no MI reward to train an MI value head on: "
                "drop policy_kwargs['mi_value_head'] or use an MI-shaping learner (CTDL, CTDUL)"
            )
        self._collector = None
        self._lstm_states: LSTMStates | None = None
        self._held_exploration = (
            None if self.exploration_repeat is None else HeldExploration(self.exploration_repeat)
        )
        self._delivery_window: deque[float] = deque(maxlen=self._stats_window_size)
        self._delivery_exit_window: deque[float] = deque(maxlen=self._stats_window_size)

    def _complete_policy_kwargs(self) -> None:
        """Add to :attr:`policy_kwargs` (saved with the model) what the policy needs of the env's
        channel (QMIX's and MAA2C's ``state_dim``); nothing here."""

    def _make_episode_buffer(self, obs_dims: dict[str, int]) -> EpisodeReplayBuffer:
        """The buffer of whole episodes the updates sample, stored as :attr:`episode_buffer_attribute`."""
        raise NotImplementedError

    def set_random_seed(self, seed: int | None = None) -> None:
        """Seed SB3's generators and the learner's own (exploration, replay sampling, fictitious draws)."""
        super().set_random_seed(seed)
        self._rng = np.random.default_rng(seed)

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """SB3's ``set_env``, refusing an env of another task than the model's, or one without
        the capabilities the learner needs: its episodes and its targets are of that task."""
        self._check_channel(env)
        wrapped = self._wrap_env(env, self.verbose)
        self.channel = self._env_channel(wrapped)
        super().set_env(env, force_reset=force_reset)

    def learn(self: SelfAlgorithm, *args: Any, **kwargs: Any) -> SelfAlgorithm:
        """:meth:`EpisodeRolloutAlgorithm.learn`, refusing a model without an env in one line."""
        if self.env is None:
            raise ValueError(
                f"this {type(self).__name__} has no env to learn on: pass env= to {type(self).__name__}.load "
                "or call set_env(env) first"
            )
        return super().learn(*args, **kwargs)

    def _excluded_save_params(self) -> list[str]:
        # per-episode state: every learn() starts fresh episodes; the channel is the env's
        return [
            *super()._excluded_save_params(),
            "channel",
            "_collector",
            "_lstm_states",
            "_held_exploration",
            "_env_states_batch",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        """The policy and its optimizer's state (Adam's moments), as SB3's DQN saves them: a
        resumed run continues the same optimisation, not a restarted one."""
        return ["policy", "policy.optimizer"], []

    # ------------------------------------------------------------------ hooks
    def _rewards(self, batch: EpisodeBatch, agent_index: int | None = None) -> th.Tensor:
        """The training reward of each stored step, ``(B, T)``: agent ``agent_index``'s, or the
        team's where None (a mixer's or a central critic's). Here the env's team reward for all."""
        return batch.rewards

    def _unroll(self, batch: EpisodeBatch, agent: str, observations: th.Tensor | None = None) -> CNetOutput:
        """Agent ``agent``'s online network over the batch's episodes (batch-first), from a zero
        state; ``observations`` replaces the stored ones (DIAL's live messages). The heads run on
        each episode's observations only: Q-values and messages after its last one are 0."""
        obs = batch.observations[agent] if observations is None else observations
        return batch_first(self.policy.q_net[agent](obs.transpose(0, 1), steps=observed_steps(batch).t()))

    def _prepare_batch(self, batch: EpisodeBatch) -> EpisodeBatch:
        """A sampled batch as the update's losses read it (a learned MI source trains on it and
        refreshes its values); here as sampled."""
        return batch

    def _losses(self, batch: EpisodeBatch, online: dict[str, CNetOutput]) -> dict[str, th.Tensor]:
        """The named losses of one update, summed before the backward pass; ``online`` holds every
        agent's online unroll of ``batch`` (batch-first)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ training
    def train(self, gradient_steps: int, batch_size: int) -> None:
        """``gradient_steps`` joint updates of all agents on episodes sampled from the buffer."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        logs: dict[str, list[float]] = defaultdict(list)
        parameters = self.policy.trainable_parameters()
        for _ in range(gradient_steps):
            batch = self._prepare_batch(self._episode_buffer.sample(batch_size, self._rng))
            online = {agent: self._unroll(batch, agent) for agent in AGENTS}
            losses = self._losses(batch, online)
            loss = th.stack(list(losses.values())).sum()
            self.policy.optimizer.zero_grad()
            loss.backward()
            # foreach: one call for all norms and one for the scaling, the same values as the loop
            th.nn.utils.clip_grad_norm_(parameters, self.max_grad_norm, foreach=True)
            self.policy.optimizer.step()
            self._n_updates += 1
            if self._n_updates % self.target_update_interval == 0:
                self.policy.update_targets()
            for name, value in losses.items():
                logs[name].append(value.item())
            logs["loss"].append(loss.item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        for name, values in logs.items():
            self.logger.record(f"train/{name}", float(np.mean(values)))
