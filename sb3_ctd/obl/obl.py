"""OBL: off-belief learning with the exact pi_0 belief of :mod:`sb3_ctd.maze.belief`."""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import torch as th

from sb3_ctd.common.buffers import EpisodeBatch, FieldSpec
from sb3_ctd.common.cnet import CNet
from sb3_ctd.common.q_learning import RecurrentQAlgorithm
from sb3_ctd.common.rollout import StepContext
from sb3_ctd.maze.belief import (
    fictitious_states_for_receiver,
    fictitious_states_for_sender,
    receiver_belief_init,
    receiver_belief_step,
)
from sb3_ctd.maze.core import AGENTS, Maze, MazeState
from sb3_ctd.maze.mi import mi_rewards
from sb3_ctd.maze.sampling import sample_categorical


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

    With ``reinit_decoys`` each env's belief uses its episode's decoy layout (the sender sees it).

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

    def _setup_model(self) -> None:
        super()._setup_model()
        self._belief: dict[str, np.ndarray] | None = None

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_belief"]

    def _extra_fields(self) -> dict[str, FieldSpec]:
        fields = super()._extra_fields()
        for agent in AGENTS:
            # Space.shape is Optional; the agents' spaces have one
            dim = int(np.prod(cast(tuple[int, ...], self.observation_space[agent].shape)))
            fields[f"fict_obs/{agent}"] = ((2, dim), np.dtype(np.float32))
            fields[f"fict_rewards/{agent}"] = ((2,), np.dtype(np.float32))
            fields[f"fict_dones/{agent}"] = ((2,), np.dtype(bool))
            fields[f"fict_mi/{agent}"] = ((2,), np.dtype(np.float32))
        return fields

    # ------------------------------------------------------------------ rollout: fictitious steps
    @property
    def _fictitious_targets(self) -> bool:
        """Whether the targets are OBL's (a learner that switches to other targets skips the
        simulation of fictitious steps, whose stored fields then stay 0)."""
        return True

    def _pre_step_extras(self, context: StepContext) -> dict[str, np.ndarray]:
        if not self._fictitious_targets:
            return {}
        assert self.env is not None
        assert self.maze_config is not None  # set up with the model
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
            for name, value in self._fictitious_steps(maze, part, context, idx).items():
                if name not in extras:
                    extras[name] = np.zeros((n_envs, *value.shape[1:]), dtype=value.dtype)
                extras[name][idx] = value
            self._advance_belief(maze, part, context.actions[idx], idx)
        return extras

    def _advance_belief(self, maze: Maze, real: MazeState, actions: np.ndarray, idx: np.ndarray) -> None:
        """Filter the receiver's belief to t (it was at t-1) and remember the real cells and action."""
        b = self._belief
        assert b is not None  # made by _pre_step_extras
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
        self, maze: Maze, real: MazeState, context: StepContext, idx: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Two fictitious steps from each agent's belief; that agent's observations, rewards, ends, MI.

        Both learners' continuations advance together, so that each network reads the fictitious
        observations it is given at one step in one call (four calls a step instead of six).
        """
        n = len(idx)
        b = self._belief
        assert b is not None  # made by _pre_step_extras
        for_sender, *_ = fictitious_states_for_sender(
            maze, real, b["sender_prev"][idx], b["sender_action_prev"][idx], self._rng
        )
        for_receiver, *_ = fictitious_states_for_receiver(
            maze, real, b["alpha"][idx], b["receiver_prev"][idx], self._rng
        )
        fict = [for_sender, for_receiver]  # s'_t for learner k, in AGENTS order
        every = n == len(context.actions)  # one maze for all envs (no redrawn decoys): no row picking
        rows = slice(None) if every else th.as_tensor(idx, device=self.device)
        before = [(context.state_before.h[j, rows], context.state_before.c[j, rows]) for j in range(2)]
        after = [(context.state_after.h[j, rows], context.state_after.c[j, rows]) for j in range(2)]
        # step 1: learner k's real action; its partner 1-k reads s'_t from its real state (one call
        # per network: the sender is the receiver's partner and the other way round)
        first, partner_state = [], []
        for k in range(2):
            q_p, state = self._agent_step(1 - k, _observation(maze, AGENTS[1 - k], fict[k]), before[1 - k])
            partner_state.append(state)
            first.append(
                maze.step(
                    fict[k], *_joint(k, context.actions[idx, k], self._sample(q_p)), self._rng.random(n)
                )
            )
        # step 2: network j reads its learner's continuation (k = j, from the real state after o_t)
        # and its partner's (k = 1 - j, from the state after s'_t), stacked into one batch
        # [k][j]: agent j's action in learner k's continuation (each filled by the loop below)
        actions = cast(list[list[np.ndarray]], [[None, None], [None, None]])
        for j in range(2):
            obs = np.concatenate([_observation(maze, AGENTS[j], first[k].state) for k in (j, 1 - j)])
            state = cast(
                tuple[th.Tensor, th.Tensor],
                tuple(th.cat([a, p]) for a, p in zip(after[j], partner_state[1 - j])),
            )
            q, _ = self._agent_step(j, obs, state)
            drawn = self._sample(q)
            actions[j][j], actions[1 - j][j] = drawn[:n], drawn[n:]
        mi = mi_rewards(maze)
        extras: dict[str, np.ndarray] = {}
        for k, learner in enumerate(AGENTS):
            second = maze.step(first[k].state, actions[k][0], actions[k][1], self._rng.random(n))
            extras[f"fict_obs/{learner}"] = np.stack(
                [_observation(maze, learner, first[k].state), _observation(maze, learner, second.state)],
                axis=1,
            )
            extras[f"fict_rewards/{learner}"] = np.stack([first[k].reward, second.reward], axis=1)
            extras[f"fict_dones/{learner}"] = np.stack(
                [first[k].terminated | first[k].truncated, second.terminated | second.truncated], axis=1
            )
            extras[f"fict_mi/{learner}"] = np.stack(
                [mi[fict[k].sender, fict[k].receiver], mi[first[k].state.sender, first[k].state.receiver]],
                axis=1,
            )
        return extras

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
