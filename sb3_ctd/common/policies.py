"""The C-Net policy: one recurrent dueling Q-network per agent (R2D2 body with a DIAL message head)."""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import Schedule
from torch import nn

from sb3_ctd.channel.protocol import AGENTS
from sb3_ctd.common.cnet import CNet, LSTMStates, hints_from_messages


def stack_agents(q_values: dict[str, th.Tensor]) -> th.Tensor:
    """Both agents' Q-values ``(n, 2, max n_actions)``; an agent with fewer actions is padded
    with -inf (probability 0, never the argmax)."""
    width = max(q.shape[-1] for q in q_values.values())
    padded = [F.pad(q_values[a], (0, width - q_values[a].shape[-1]), value=-th.inf) for a in AGENTS]
    return th.stack(padded, dim=1)


class MlpLstmPolicy(BasePolicy):
    """C-Net policy for the two agents of a cheap-talk env; no parameters are shared between the roles.

    Holds ``q_net`` and ``q_net_target`` (``nn.ModuleDict`` keyed by agent name) and one Adam
    optimizer over every trained module (Adam is per-parameter, so this equals one optimizer per
    agent). Actions are joint, ``MultiDiscrete([7, 7])`` ordered ``(sender, receiver)``; the
    recurrent state is carried like sb3-contrib's ``RecurrentPPO``.

    :param temperature: the Boltzmann temperature of :meth:`action_probabilities` (the policy's
        distribution, softmax of Q over the temperature).

    :param message_hints: :meth:`predict` chooses the sender's message action by its message
        (:func:`hints_from_messages`); DIAL learners set it while DIAL is on, and a policy saved
        on its own keeps it.
    :param mi_value_head: each C-Net gets a second dueling head for the MI reward's part of Q
        (trained by the MI-shaping learners on the MI reward alone), so that a learner can drop
        that part at once (:attr:`mi_in_q_values`) instead of waiting for it to decay.
    :param mi_in_q_values: whether the Q-values include the MI head's part (with ``mi_value_head``).
    :param message_actions: the sender's message actions (the channel protocol's; None: its
        last two actions, as in PBMaze and in policies saved before the protocol). With two, DIAL's
        message is one real value; with more, one entry per message action.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.MultiDiscrete,
        lr_schedule: Schedule,
        lstm_hidden_size: int = 128,
        hidden_size: int = 128,
        temperature: float = 1.0,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        message_hints: bool = False,
        mi_value_head: bool = False,
        mi_in_q_values: bool = True,
        message_actions: tuple[int, ...] | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=False,
        )
        if not isinstance(observation_space, spaces.Dict) or set(observation_space.spaces) != set(AGENTS):
            raise ValueError(
                f"MlpLstmPolicy needs Dict observations with keys {AGENTS}, got {observation_space}"
            )
        if not isinstance(action_space, spaces.MultiDiscrete) or len(action_space.nvec) != 2:
            raise ValueError(f"MlpLstmPolicy needs MultiDiscrete([n, n]) joint actions, got {action_space}")
        self.lstm_hidden_size = lstm_hidden_size
        self.hidden_size = hidden_size
        self.temperature = float(temperature)
        self.n_actions = [int(n) for n in action_space.nvec]
        self.message_hints = bool(message_hints)
        n_sender = self.n_actions[0]
        if message_actions is None:
            message_actions = (n_sender - 2, n_sender - 1)
        self.message_actions = tuple(int(a) for a in message_actions)
        self.mi_value_head = bool(mi_value_head)
        self.q_net = self._make_networks()
        self.q_net_target = self._make_networks()
        self.q_net_target.load_state_dict(self.q_net.state_dict())
        self.q_net_target.requires_grad_(False)
        self.q_net_target.train(False)
        self.mi_in_q_values = mi_in_q_values
        self._make_extra_modules()
        # fused: Adam's whole step in one kernel, 2.7x cheaper than foreach on this CPU (0.46 ms)
        optimizer_kwargs = (
            {"fused": True, **self.optimizer_kwargs}
            if optimizer_class is th.optim.Adam
            else self.optimizer_kwargs
        )
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]  # SB3 types it type[Optimizer]
            self.trainable_parameters(), lr=lr_schedule(1), **optimizer_kwargs
        )

    def _make_extra_modules(self) -> None:
        """Build further trained modules and their targets (a mixer, say) before the optimizer is
        made; list them in :meth:`target_pairs`."""

    @property
    def mi_in_q_values(self) -> bool:
        """Whether every C-Net's Q-values include its MI head's part (False without MI heads)."""
        return self.mi_value_head and cast(CNet, self.q_net[AGENTS[0]]).include_mi

    @mi_in_q_values.setter
    def mi_in_q_values(self, value: bool) -> None:
        for nets in (self.q_net, self.q_net_target):
            for net in nets.values():
                cast(CNet, net).include_mi = self.mi_value_head and bool(value)

    def target_pairs(self) -> list[tuple[nn.Module, nn.Module]]:
        """Every trained module with its target copy. A subclass that adds a trained module (a
        mixer, say) lists it here, and the optimizer, the clipping and the target copies cover it."""
        return [(self.q_net, self.q_net_target)]

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters the optimizer updates: those of every online module of :meth:`target_pairs`."""
        return [p for online, _ in self.target_pairs() for p in online.parameters()]

    def update_targets(self) -> None:
        """Copy every online module to its target."""
        with th.no_grad():
            for online, target in self.target_pairs():
                for p_target, p in zip(target.parameters(), online.parameters(), strict=True):
                    p_target.copy_(p)

    def _make_networks(self) -> nn.ModuleDict:
        obs_space = cast(spaces.Dict, self.observation_space)  # checked in __init__
        return nn.ModuleDict(
            {
                agent: CNet(
                    # Space.shape is Optional; the agents' (Box) spaces have one
                    int(np.prod(cast(tuple[int, ...], obs_space[agent].shape))),
                    n,
                    self.lstm_hidden_size,
                    self.hidden_size,
                    mi_head=self.mi_value_head,
                    message_dim=1 if len(self.message_actions) == 2 else len(self.message_actions),
                )
                for agent, n in zip(AGENTS, self.n_actions)
            }
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.pop("normalize_images", None)  # flat vector observations: never images
        data.update(
            lstm_hidden_size=self.lstm_hidden_size,
            hidden_size=self.hidden_size,
            temperature=self.temperature,
            lr_schedule=self._dummy_schedule,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            message_hints=self.message_hints,
            message_actions=self.message_actions,
            mi_value_head=self.mi_value_head,
            mi_in_q_values=self.mi_in_q_values,
        )
        return data

    @staticmethod
    def _dummy_schedule(_: float) -> float:
        return 0.0

    # ------------------------------------------------------------------ recurrent stepping
    def initial_state(self, n_envs: int) -> LSTMStates:
        zeros = th.zeros(len(AGENTS), n_envs, self.lstm_hidden_size, device=self.device)
        return LSTMStates(zeros, zeros.clone())

    def step(
        self, obs: dict[str, th.Tensor], state: LSTMStates, episode_start: th.Tensor | None = None
    ) -> tuple[dict[str, th.Tensor], dict[str, th.Tensor], LSTMStates]:
        """One time step for a batch of envs: Q-values and messages per agent and the new state.

        ``episode_start`` (bool, one per env) zeroes the state first, as an episode begins.
        """
        if episode_start is not None:
            keep = (~episode_start.bool()).float().view(1, -1, 1)
            state = LSTMStates(state.h * keep, state.c * keep)
        q_values, messages, hs, cs = {}, {}, [], []
        for k, agent in enumerate(AGENTS):
            out = cast(CNet, self.q_net[agent]).step(obs[agent].float(), (state.h[k], state.c[k]))
            q_values[agent], messages[agent] = out.q_values, out.message
            hs.append(out.state[0])
            cs.append(out.state[1])
        return q_values, messages, LSTMStates(th.stack(hs), th.stack(cs))

    def probabilities(self, q_values: th.Tensor) -> th.Tensor:
        """The policy's distribution over actions: softmax of Q over the temperature."""
        return th.softmax(q_values / self.temperature, dim=-1)

    # ------------------------------------------------------------------ SB3 API
    def _prepare(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, np.ndarray] | None,
        episode_start: np.ndarray | None,
    ) -> tuple[dict[str, th.Tensor], LSTMStates, th.Tensor, bool]:
        if not isinstance(observation, dict) or set(observation) != set(AGENTS):
            raise ValueError(f"observation must be a dict with keys {AGENTS}")
        obs_tensor, vectorized = self.obs_to_tensor(observation)
        obs_tensor = cast(dict[str, th.Tensor], obs_tensor)  # a dict observation gives a dict of tensors
        n_envs = obs_tensor[AGENTS[0]].shape[0]
        if state is None:
            lstm_state = self.initial_state(n_envs)
        else:
            h, c = (th.as_tensor(np.asarray(x), dtype=th.float32, device=self.device) for x in state)
            expected = (len(AGENTS), n_envs, self.lstm_hidden_size)
            if tuple(h.shape) != expected or tuple(c.shape) != expected:
                raise ValueError(f"state must be a pair of arrays of shape {expected}, got {tuple(h.shape)}")
            lstm_state = LSTMStates(h, c)
        if episode_start is None:
            episode_start = np.zeros(n_envs, dtype=bool)
        starts = th.as_tensor(np.asarray(episode_start, dtype=bool).reshape(n_envs), device=self.device)
        return obs_tensor, lstm_state, starts, vectorized

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """Joint actions ``(n_envs, 2)`` (or ``(2,)`` for one observation) and the next state.

        Greedy when ``deterministic``, else sampled from :meth:`probabilities`.
        """
        probs, q_values, messages, new_state, vectorized = self._forward_numpy(
            observation, state, episode_start
        )
        if deterministic:
            actions = q_values.argmax(-1)
        else:
            flat = th.as_tensor(probs).flatten(0, -2)
            actions = th.multinomial(flat, 1).view(probs.shape[:-1]).numpy()
        if self.message_hints:
            actions[:, 0] = hints_from_messages(actions[:, 0], messages, self.message_actions)
        if not vectorized:
            actions = actions[0]
        return actions, new_state

    def action_probabilities(
        self,
        observation: dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """The policy's action distribution ``(n_envs, 2, n_actions)`` and the next state."""
        probs, _, _, new_state, _ = self._forward_numpy(observation, state, episode_start)
        return probs, new_state

    def q_values(
        self,
        observation: dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """Each agent's Q-values ``(n_envs, 2, n_actions)`` and the next state."""
        _, q_values, _, new_state, _ = self._forward_numpy(observation, state, episode_start)
        return q_values, new_state

    def sender_messages(
        self,
        observation: dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
    ) -> np.ndarray:
        """The sender's real-valued DIAL message ``(n_envs,)`` (``(n_envs, k)`` with ``k > 2``
        message actions) for these observations."""
        return self._forward_numpy(observation, state, episode_start)[2]

    def _forward_numpy(self, observation, state, episode_start):
        self.set_training_mode(False)
        obs_tensor, lstm_state, starts, vectorized = self._prepare(observation, state, episode_start)
        with th.no_grad():
            q, messages, new_state = self.step(obs_tensor, lstm_state, starts)
            q_values = stack_agents(q)  # (n, 2, n_actions)
            probs = self.probabilities(q_values)
        return (
            probs.cpu().numpy(),
            q_values.cpu().numpy(),
            messages[AGENTS[0]].cpu().numpy(),
            (new_state.h.cpu().numpy(), new_state.c.cpu().numpy()),
            vectorized,
        )

    def _predict(self, observation, deterministic: bool = False) -> th.Tensor:  # pragma: no cover - SB3 hook
        raise NotImplementedError("MlpLstmPolicy is recurrent: use predict(obs, state, episode_start)")
