"""QMIX's policy: the per-agent recurrent C-Nets plus a monotonic mixing network and its target."""

from __future__ import annotations

from typing import Any

import torch as th
from torch import nn

from sb3_ctd.common.policies import MlpLstmPolicy


def _positive_int(**values: Any) -> None:
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")


class QMixer(nn.Module):
    """The monotonic mixing network of QMIX (Rashid et al. 2018).

    ``Q_tot = elu(q @ |W1(s)| + b1(s)) @ |W2(s)| + V(s)``: hypernetworks of the global state ``s``
    give the weights of a one-hidden-layer mixing network over the agents' Q-values; their absolute
    values keep every weight non-negative, so that ``dQ_tot / dQ_i >= 0`` (the argmax of ``Q_tot``
    is the agents' own argmaxes). The biases are unconstrained functions of the state: ``b1(s)``
    one linear layer, ``V(s)`` two.

    :param state_dim: size of the global state vector.
    :param n_agents: number of agents mixed.
    :param embed_dim: width of the mixing network's hidden layer (the paper: 32).
    :param hypernet_hidden_size: width of the hidden layer of the weight hypernetworks (the
        paper: 64, with one hyper layer: ``Linear -> ReLU -> Linear``).
    """

    def __init__(
        self, state_dim: int, n_agents: int = 2, embed_dim: int = 32, hypernet_hidden_size: int = 64
    ):
        super().__init__()
        _positive_int(
            state_dim=state_dim,
            n_agents=n_agents,
            embed_dim=embed_dim,
            hypernet_hidden_size=hypernet_hidden_size,
        )
        self.state_dim, self.n_agents, self.embed_dim = state_dim, n_agents, embed_dim
        self.hyper_w1 = nn.Sequential(
            nn.Linear(state_dim, hypernet_hidden_size),
            nn.ReLU(),
            nn.Linear(hypernet_hidden_size, embed_dim * n_agents),
        )
        self.hyper_w2 = nn.Sequential(
            nn.Linear(state_dim, hypernet_hidden_size), nn.ReLU(), nn.Linear(hypernet_hidden_size, embed_dim)
        )
        self.hyper_b1 = nn.Linear(state_dim, embed_dim)
        self.hyper_v = nn.Sequential(nn.Linear(state_dim, embed_dim), nn.ReLU(), nn.Linear(embed_dim, 1))

    def weights(self, states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The mixing weights for ``states`` ``(..., state_dim)``: ``|W1|`` ``(..., n_agents, embed)``
        and ``|W2|`` ``(..., embed)``, all >= 0."""
        w1 = self.hyper_w1(states).abs().unflatten(-1, (self.n_agents, self.embed_dim))
        return w1, self.hyper_w2(states).abs()

    def forward(self, agent_qs: th.Tensor, states: th.Tensor) -> th.Tensor:
        """``Q_tot`` ``(...)`` of the agents' Q-values ``(..., n_agents)`` in ``states``
        ``(..., state_dim)``."""
        w1, w2 = self.weights(states)
        hidden = nn.functional.elu((agent_qs.unsqueeze(-2) @ w1).squeeze(-2) + self.hyper_b1(states))
        return (hidden * w2).sum(-1) + self.hyper_v(states).squeeze(-1)


class QMixPolicy(MlpLstmPolicy):
    """The C-Net policy (one recurrent dueling Q-network per agent, acting on its own observations)
    with QMIX's mixer and target mixer, listed in :meth:`target_pairs` so that the optimizer, the
    gradient clipping, the target copies and save/load cover them.

    :param state_dim: size of the global state (the maze's ``state_dim``).
    :param mixing_embed_dim: the mixer's hidden width (the paper: 32).
    :param hypernet_hidden_size: the hypernetworks' hidden width (the paper: 64).
    :param kwargs: see :class:`MlpLstmPolicy`.
    """

    def __init__(
        self,
        *args: Any,
        state_dim: int = 8,
        mixing_embed_dim: int = 32,
        hypernet_hidden_size: int = 64,
        **kwargs: Any,
    ):
        _positive_int(
            state_dim=state_dim, mixing_embed_dim=mixing_embed_dim, hypernet_hidden_size=hypernet_hidden_size
        )
        # read by _make_extra_modules, which MlpLstmPolicy.__init__ calls
        self.state_dim = state_dim
        self.mixing_embed_dim = mixing_embed_dim
        self.hypernet_hidden_size = hypernet_hidden_size
        super().__init__(*args, **kwargs)

    def _make_extra_modules(self) -> None:
        def mixer() -> QMixer:
            return QMixer(
                self.state_dim, len(self.n_actions), self.mixing_embed_dim, self.hypernet_hidden_size
            )

        self.mixer = mixer()
        self.mixer_target = mixer()
        self.mixer_target.load_state_dict(self.mixer.state_dict())
        self.mixer_target.requires_grad_(False)
        self.mixer_target.train(False)

    def target_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        return [*super().target_pairs(), (self.mixer, self.mixer_target)]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            state_dim=self.state_dim,
            mixing_embed_dim=self.mixing_embed_dim,
            hypernet_hidden_size=self.hypernet_hidden_size,
        )
        return data
