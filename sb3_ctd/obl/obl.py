"""OBL: off-belief learning with the exact pi_0 belief of :mod:`sb3_ctd.belief`."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from sb3_ctd.belief import (
    fictitious_states_for_receiver,
    fictitious_states_for_sender,
    receiver_belief_init,
    receiver_belief_step,
)
from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm, StepContext
from sb3_ctd.common.buffers import EpisodeBatch, FieldSpec
from sb3_ctd.common.policies import AGENTS, LSTMStates
from sb3_ctd.envs.core import Maze, MazeState
from sb3_ctd.mi import mi_reward_table


class OBL(RecurrentMultiAgentAlgorithm):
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

    With ``reinit_decoys`` each env's belief uses its episode's decoy layout (the sender sees it).

    :param temperature: Boltzmann temperature of pi_1 (the paper: 0.1).
    :param kwargs: see :class:`RecurrentMultiAgentAlgorithm`.
    """

    def __init__(self, policy, env, temperature: float = 0.1, **kwargs: Any):
        super().__init__(policy, env, temperature=temperature, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        self._mi_tables: dict[int, np.ndarray] = {}
        self._belief: dict[str, np.ndarray] | None = None

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_mi_tables", "_belief"]

    def _extra_fields(self) -> dict[str, FieldSpec]:
        fields = super()._extra_fields()
        for agent in AGENTS:
            dim = int(np.prod(self.observation_space[agent].shape))
            fields[f"fict_obs/{agent}"] = ((2, dim), np.dtype(np.float32))
            fields[f"fict_rewards/{agent}"] = ((2,), np.dtype(np.float32))
            fields[f"fict_dones/{agent}"] = ((2,), np.dtype(bool))
            fields[f"fict_mi/{agent}"] = ((2,), np.dtype(np.float32))
        return fields

    # ------------------------------------------------------------------ rollout: fictitious steps
    def _pre_step_extras(self, context: StepContext) -> dict[str, np.ndarray]:
        assert self.env is not None
        n_envs = self.env.num_envs
        real = MazeState(*map(np.stack, zip(*self.env.get_attr("maze_state"))))
        mazes = self.env.get_attr("maze") if self.maze_config.reinit_decoys else [self.maze] * n_envs
        if self._belief is None or len(self._belief["receiver_prev"]) != n_envs:
            self._belief = {
                "alpha": receiver_belief_init(self.maze, (n_envs,)),
                "receiver_prev": np.zeros(n_envs, dtype=np.int64),
                "sender_prev": np.zeros(n_envs, dtype=np.int64),
                "sender_action_prev": np.zeros(n_envs, dtype=np.int64),
            }
        extras: dict[str, np.ndarray] = {}
        for maze, idx in _group_by_maze(mazes):
            part = MazeState(*(field[idx] for field in real))
            for k in range(len(AGENTS)):
                for name, value in self._fictitious_steps(maze, k, part, context, idx).items():
                    if name not in extras:
                        extras[name] = np.zeros((n_envs, *value.shape[1:]), dtype=value.dtype)
                    extras[name][idx] = value
            self._advance_belief(maze, part, context.actions[idx], idx)
        return extras

    def _advance_belief(self, maze: Maze, real: MazeState, actions: np.ndarray, idx: np.ndarray) -> None:
        """Filter the receiver's belief to t (it was at t-1) and remember the real cells and action."""
        b = self._belief
        alpha = receiver_belief_init(maze, (len(idx),))
        later = real.t > 0
        if later.any():
            alpha[later] = receiver_belief_step(
                maze, b["alpha"][idx][later], b["receiver_prev"][idx][later], real.token[later]
            )
        b["alpha"][idx] = alpha
        b["receiver_prev"][idx] = real.receiver
        b["sender_prev"][idx] = real.sender
        b["sender_action_prev"][idx] = actions[:, 0]

    def _fictitious_steps(
        self, maze: Maze, k: int, real: MazeState, context: StepContext, idx: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Two fictitious steps from agent k's belief; agent k's observations, rewards, ends and MI."""
        learner, partner = AGENTS[k], AGENTS[1 - k]
        b = self._belief
        if learner == "receiver":
            fict, _, _ = fictitious_states_for_receiver(
                maze, real, b["alpha"][idx], b["receiver_prev"][idx], self._rng
            )
        else:
            fict, _, _ = fictitious_states_for_sender(
                maze, real, b["sender_prev"][idx], b["sender_action_prev"][idx], self._rng
            )
        q_p, partner_state = self._agent_step(
            1 - k, _observation(maze, partner, fict), context.state_before, idx
        )
        a_partner = self._sample(q_p)
        first = maze.step(fict, *_joint(k, context.actions[idx, k], a_partner), self._rng.random(len(idx)))
        obs_1 = _observation(maze, learner, first.state)
        q_l, _ = self._agent_step(k, obs_1, context.state_after, idx)
        q_p, _ = self._agent_step(1 - k, _observation(maze, partner, first.state), partner_state, None)
        second = maze.step(
            first.state, *_joint(k, self._sample(q_l), self._sample(q_p)), self._rng.random(len(idx))
        )
        mi = self._mi_table(maze)
        return {
            f"fict_obs/{learner}": np.stack([obs_1, _observation(maze, learner, second.state)], axis=1),
            f"fict_rewards/{learner}": np.stack([first.reward, second.reward], axis=1),
            f"fict_dones/{learner}": np.stack(
                [first.terminated | first.truncated, second.terminated | second.truncated], axis=1
            ),
            f"fict_mi/{learner}": np.stack(
                [mi[fict.sender, fict.receiver], mi[first.state.sender, first.state.receiver]], axis=1
            ),
        }

    def _agent_step(
        self, k: int, obs: np.ndarray, state: LSTMStates | tuple[th.Tensor, th.Tensor], idx: np.ndarray | None
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """Agent k's online Q-values after reading ``obs`` from a recurrent state (rows ``idx`` of a
        both-agent :class:`LSTMStates`, or a single-agent ``(h, c)`` pair when ``idx`` is None)."""
        if idx is not None:
            rows = th.as_tensor(idx, device=self.device)
            state = (state.h[k : k + 1, rows], state.c[k : k + 1, rows])
        with th.no_grad():
            out = self.policy.q_net[AGENTS[k]](th.as_tensor(obs, device=self.device)[None], state)
        return out.q_values[0], out.state

    def _sample(self, q_values: th.Tensor) -> np.ndarray:
        """One pi_1 action per row: Boltzmann over Q at the policy's temperature."""
        return th.multinomial(self.policy.probabilities(q_values), 1).squeeze(-1).cpu().numpy()

    def _mi_table(self, maze: Maze) -> np.ndarray:
        key = id(maze)
        if key not in self._mi_tables:
            if len(self._mi_tables) > 64:  # redrawn decoy layouts: keep the cache small
                self._mi_tables.clear()
            self._mi_tables[key] = mi_reward_table(maze)
        return self._mi_tables[key]

    # ------------------------------------------------------------------ training: fictitious targets
    def _td_targets(self, batch: EpisodeBatch, agent_index: int, q_online: th.Tensor) -> th.Tensor:
        agent = AGENTS[agent_index]
        net = self.policy.q_net_target[agent]
        h, c = net.states_along(batch.observations[agent][:, :-1].transpose(0, 1))  # (T, B, H)
        horizon, n = h.shape[:2]
        fict = batch.extras[f"fict_obs/{agent}"].transpose(0, 1).reshape(horizon * n, 2, -1).transpose(0, 1)
        out = net(fict, (h.reshape(1, horizon * n, -1), c.reshape(1, horizon * n, -1)))
        bootstrap = out.q_values[1].max(-1).values.reshape(horizon, n).transpose(0, 1)
        rewards = batch.extras[f"fict_rewards/{agent}"] + self.beta * batch.extras[f"fict_mi/{agent}"]
        alive = (~batch.extras[f"fict_dones/{agent}"]).float()
        g = self.gamma
        return rewards[..., 0] + g * alive[..., 0] * (rewards[..., 1] + g * alive[..., 1] * bootstrap)


def _group_by_maze(mazes: list[Maze]) -> list[tuple[Maze, np.ndarray]]:
    groups: dict[int, tuple[Maze, list[int]]] = {}
    for i, maze in enumerate(mazes):
        groups.setdefault(id(maze), (maze, []))[1].append(i)
    return [(maze, np.array(idx)) for maze, idx in groups.values()]


def _observation(maze: Maze, agent: str, state: MazeState) -> np.ndarray:
    if agent == "sender":
        return maze.sender_observation(state.sender, state.goal)
    return maze.receiver_observation(state.receiver, state.token)


def _joint(k: int, learner_action: np.ndarray, partner_action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sender action, receiver action) given agent k's and its partner's."""
    return (learner_action, partner_action) if k == 0 else (partner_action, learner_action)
