"""The global state of each step, stored with the episodes, for centralised learners (QMIX, MAA2C)."""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.common.buffers import FieldSpec
from sb3_ctd.common.rollout import StepContext
from sb3_ctd.maze.core import ACTION_TOKEN, GOAL_NAMES, MazeState


class GlobalStateAlgorithm(RecurrentMultiAgentAlgorithm):
    """Stores :meth:`Maze.global_state` (what ``PBMazeEnv.state()`` returns) of the state each step
    was taken in (``state``) and of the state it led to (``next_state``, so the final state of every
    episode is kept too), both ``(state_dim,)`` float32 per step.

    ``state`` is read from the envs before they step. ``next_state`` is built from that state and
    the step's ``info`` (positions after the step, the delivered token, ``t + 1``): a finished env
    is reset inside the VecEnv's step, so its own state then is the next episode's first one.
    """

    def _extra_fields(self) -> dict[str, FieldSpec]:
        dim = (self.maze.state_dim,)
        return {
            **super()._extra_fields(),
            "state": (dim, np.dtype(np.float32)),
            "next_state": (dim, np.dtype(np.float32)),
        }

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_states_acted_in"]

    def _pre_step_extras(self, context: StepContext) -> dict[str, np.ndarray]:
        assert self.env is not None
        self._states_acted_in = MazeState(*map(np.stack, zip(*self.env.get_attr("maze_state"))))
        return {**super()._pre_step_extras(context), "state": self.maze.global_state(self._states_acted_in)}

    def _step_extras(self, context: StepContext, infos: list[dict[str, Any]]) -> dict[str, np.ndarray]:
        before = self._states_acted_in
        maze = self.maze
        delivered = np.array([bool(info["message_delivered"]) for info in infos])
        after = MazeState(
            np.array([maze.sender_cell(*info["sender_pos"]) for info in infos]),
            np.array([maze.receiver_cell(*info["receiver_pos"]) for info in infos]),
            np.array([GOAL_NAMES.index(info["goal"]) for info in infos]),
            (ACTION_TOKEN[context.actions[:, 0]] * delivered).astype(np.int8),
            before.t + 1,
        )
        return {**super()._step_extras(context, infos), "next_state": maze.global_state(after)}
