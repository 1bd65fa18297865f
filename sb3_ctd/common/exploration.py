"""Exploration and learning-rate schedules of the learners: small functions of the step count, and
the mixin through which the learner base applies them (:class:`ExplorationMixin`).

Epsilon decays linearly per env step after the warm-up of random play; an exploratory action can
be held for a Zeta number of steps (temporally-extended epsilon-greedy, Dabney et al., 2021), so
that exploration also walks several cells in one direction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.utils import update_learning_rate

from sb3_ctd.channel.protocol import AGENTS
from sb3_ctd.channel.sampling import sample_categorical
from sb3_ctd.common.policies import MlpLstmPolicy


def linear_epsilon(initial: float, final: float, decay: float, steps: int) -> float:
    """Epsilon after ``steps`` env steps of a linear decay from ``initial``, floored at ``final``."""
    return max(final, initial - decay * steps)


def step_learning_rate(initial: float, final: float, steps: int, steps_after_warm_up: int) -> float:
    """``initial`` for the first ``steps`` env steps after the warm-up, then ``final``."""
    return initial if steps_after_warm_up < steps else final


@dataclass
class HeldExploration:
    """The exploratory actions held per env and agent and their steps left (temporally-extended
    epsilon-greedy). A held action ends with its episode.

    :param exponent: the Zeta exponent ``mu > 1`` of the hold lengths (``P(n) ~ n^-mu``).
    """

    exponent: float
    actions: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=np.int64))
    steps: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=np.int64))

    def __call__(
        self,
        actions: np.ndarray,
        explore: np.ndarray,
        random_actions: np.ndarray,
        episode_starts: np.ndarray,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """``actions`` with each held action in its place; where ``explore`` starts a new hold
        (no hold running), ``random_actions`` is held for a fresh Zeta draw of steps."""
        if self.steps.shape != actions.shape:
            self.steps = np.zeros(actions.shape, dtype=np.int64)
            self.actions = np.zeros(actions.shape, dtype=np.int64)
        self.steps[episode_starts] = 0
        start = explore & ~(self.steps > 0)
        self.actions[start] = random_actions[start]
        self.steps[start] = rng.zipf(self.exponent, size=int(start.sum()))
        exploring = self.steps > 0
        self.steps[exploring] -= 1
        return np.where(exploring, self.actions, actions)


def greedy_actions(q_values: dict[str, th.Tensor]) -> np.ndarray:
    """Each agent's argmax action, ``(n_envs, n_agents)``."""
    return np.stack([q_values[a].argmax(-1).cpu().numpy() for a in AGENTS], axis=1)


def epsilon_greedy(
    actions: np.ndarray,
    epsilon: float,
    n_actions: np.ndarray,
    rng: np.random.Generator,
    held: HeldExploration | None = None,
    episode_starts: np.ndarray | None = None,
) -> np.ndarray:
    """``actions`` (``(n_envs, n_agents)``), each replaced by a uniform one with probability
    ``epsilon`` (no draws at all when it is 0), held for a Zeta number of steps with ``held``."""
    if epsilon == 0.0:
        return actions
    explore = rng.random(actions.shape) < epsilon
    random_actions = rng.integers(0, n_actions, size=actions.shape)
    if held is None:
        return np.where(explore, random_actions, actions)
    assert episode_starts is not None, "held exploration needs the envs' episode starts"
    return held(actions, explore, random_actions, episode_starts, rng)


class ExplorationMixin(BaseAlgorithm):
    """The behaviour policy and the learning-rate schedule of the learner base
    (:class:`~sb3_ctd.common.base.RecurrentMultiAgentAlgorithm`, which sets these attributes)."""

    policy: MlpLstmPolicy
    action_space: spaces.MultiDiscrete
    learning_starts: int
    exploration_initial_eps: float
    exploration_final_eps: float
    exploration_decay: float
    final_learning_rate: float | None
    learning_rate_steps: int
    _rng: np.random.Generator
    _held_exploration: HeldExploration | None
    _last_episode_starts: np.ndarray

    @property
    def exploration_rate(self) -> float:
        """Epsilon now: linear decay per env step after the random warm-up, down to the floor."""
        return linear_epsilon(
            self.exploration_initial_eps,
            self.exploration_final_eps,
            self.exploration_decay,
            self._steps_after_warm_up,
        )

    @property
    def current_learning_rate(self) -> float:
        """Adam's learning rate for the next update (``final_learning_rate``'s step schedule, or
        SB3's schedule of the progress)."""
        if self.final_learning_rate is None:
            return float(self.lr_schedule(self._current_progress_remaining))
        initial = float(self.learning_rate)  # type: ignore[arg-type]  # a number with a final rate
        return step_learning_rate(
            initial, self.final_learning_rate, self.learning_rate_steps, self._steps_after_warm_up
        )

    def _update_learning_rate(self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer) -> None:
        learning_rate = self.current_learning_rate
        self.logger.record("train/learning_rate", learning_rate)
        for optimizer in optimizers if isinstance(optimizers, list) else [optimizers]:
            update_learning_rate(optimizer, learning_rate)

    @property
    def _steps_after_warm_up(self) -> int:
        """Env steps since the ``learning_starts`` steps of random play ended (0 before)."""
        return max(0, self.num_timesteps - self.learning_starts)

    def _exploit_actions(self, q_values: dict[str, th.Tensor]) -> np.ndarray:
        """The policy the behaviour follows when it does not explore: softmax(Q / temperature)."""
        n_envs = len(q_values[AGENTS[0]])
        uniforms = self._rng.random((n_envs, len(AGENTS)))  # one draw per env and agent, row-major
        probs = [self.policy.probabilities(q_values[a]).cpu().numpy() for a in AGENTS]
        return np.stack([sample_categorical(p, uniforms[:, k]) for k, p in enumerate(probs)], axis=1)

    def _select_actions(self, q_values: dict[str, th.Tensor]) -> np.ndarray:
        """Behaviour policy: :meth:`_exploit_actions`, each agent's action replaced by a uniform one
        with probability :attr:`exploration_rate`, held for a Zeta number of steps with
        :attr:`exploration_repeat` (:func:`~sb3_ctd.common.exploration.epsilon_greedy`)."""
        actions = self._exploit_actions(q_values)
        return epsilon_greedy(
            actions,
            self.exploration_rate,
            self.action_space.nvec,
            self._rng,
            self._held_exploration,
            self._last_episode_starts,
        )
