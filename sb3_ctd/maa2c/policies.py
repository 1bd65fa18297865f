"""MAA2C's policy: recurrent actors per agent (the C-Net body) and a centralised state critic."""

from __future__ import annotations

from typing import Any

import torch as th
from torch import nn

from sb3_ctd.common.policies import MlpLstmPolicy


class StateCritic(nn.Module):
    """``V(s)``: an MLP of the global state with two hidden layers of ``hidden_size`` (ReLU)."""

    def __init__(self, state_dim: int, hidden_size: int = 32):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(state_dim, hidden_size),
            nn.ReLU(),
            nn.Linear(hidden_size, hidden_size),
            nn.ReLU(),
            nn.Linear(hidden_size, 1),
        )

    def forward(self, states: th.Tensor) -> th.Tensor:
        return self.net(states).squeeze(-1)


class MAA2CPolicy(MlpLstmPolicy):
    """Actors and critic of MAA2C.

    The actors are the C-Net (``q_net``, one per agent, no sharing): LSTM 128 then a two-layer MLP
    of 128, whose 7 outputs are read as the logits of the agent's policy, softmax of the logits over
    the temperature (:meth:`probabilities`); ``predict`` and ``action_probabilities`` are
    :class:`MlpLstmPolicy`'s. (The dueling split of those outputs cancels in the softmax; the
    actors' target copy that the C-Net policy keeps is not used.) The critic
    (:class:`StateCritic`, hidden 32) and its target copy are listed in :meth:`target_pairs`.

    The optimizer is one Adam with two parameter groups, the actors' (group 0) and the critic's
    (group 1), so that each keeps its own learning rate (MAA2C sets both at every update).

    :param state_dim: size of the global state (the maze's ``state_dim``).
    :param critic_hidden_size: the critic's hidden width (the paper: 32).
    :param kwargs: see :class:`MlpLstmPolicy`.
    """

    def __init__(self, *args: Any, state_dim: int = 8, critic_hidden_size: int = 32, **kwargs: Any):
        for name, value in (("state_dim", state_dim), ("critic_hidden_size", critic_hidden_size)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        self.state_dim = state_dim
        self.critic_hidden_size = critic_hidden_size
        super().__init__(*args, **kwargs)
        groups = [
            {"params": list(self.q_net.parameters())},
            {"params": list(self.critic.parameters())},
        ]
        optimizer_kwargs = (
            {"fused": True, **self.optimizer_kwargs}
            if self.optimizer_class is th.optim.Adam
            else self.optimizer_kwargs
        )
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]  # SB3 types it type[Optimizer]
            groups, lr=self.optimizer.param_groups[0]["lr"], **optimizer_kwargs
        )

    def _make_extra_modules(self) -> None:
        self.critic = StateCritic(self.state_dim, self.critic_hidden_size)
        self.critic_target = StateCritic(self.state_dim, self.critic_hidden_size)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic_target.requires_grad_(False)
        self.critic_target.train(False)

    def target_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        return [*super().target_pairs(), (self.critic, self.critic_target)]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(state_dim=self.state_dim, critic_hidden_size=self.critic_hidden_size)
        return data
