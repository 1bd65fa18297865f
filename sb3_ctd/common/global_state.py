"""The global state of each step, stored with the episodes, for centralised learners (QMIX, MAA2C)."""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_ctd.common.base import RecurrentMultiAgentAlgorithm
from sb3_ctd.common.buffers import FieldSpec
from sb3_ctd.common.rollout import StepContext


class GlobalStateAlgorithm(RecurrentMultiAgentAlgorithm):
    """Stores the env's global state (the channel protocol's ``global_state`` capability) of the
    state each step was taken in (``state``) and of the state it led to (``next_state``, so the
    final state of every episode is kept too), both ``(state_dim,)`` float32 per step.

    ``state`` is read from the envs before they step, ``next_state`` from the capability's
    :meth:`~sb3_ctd.channel.protocol.GlobalState.after_step` (a finished env is reset inside the
    VecEnv's step, so its own state then is the next episode's first one).
    """

    required_capabilities = ("global_state",)

    @property
    def state_dim(self) -> int:
        """The length of the env's global state vector (saved in ``policy_kwargs``)."""
        return int(self.policy_kwargs["state_dim"])

    def _complete_policy_kwargs(self) -> None:
        super()._complete_policy_kwargs()
        if "state_dim" not in self.policy_kwargs:
            assert self.channel.global_state is not None  # required of the env
            self.policy_kwargs = {**self.policy_kwargs, "state_dim": self.channel.global_state.dim}

    def _extra_fields(self) -> dict[str, FieldSpec]:
        dim = (self.state_dim,)
        return {
            **super()._extra_fields(),
            "state": (dim, np.dtype(np.float32)),
            "next_state": (dim, np.dtype(np.float32)),
        }

    def _pre_step_extras(self, context: StepContext) -> dict[str, np.ndarray]:
        assert self.env is not None and self.channel.global_state is not None
        state = self.channel.global_state.of(self._env_states())
        return {**super()._pre_step_extras(context), "state": state}

    def _step_extras(
        self, context: StepContext, infos: list[dict[str, Any]], next_obs: dict[str, np.ndarray]
    ) -> dict[str, np.ndarray]:
        assert self.channel.global_state is not None
        after = self.channel.global_state.after_step(self._env_states(), context.actions, infos)
        return {**super()._step_extras(context, infos, next_obs), "next_state": after}
