"""A learned pi_0 belief for OBL (``OBL(..., belief="learned")``), after Hu et al. (2021).

Off-belief learning needs, for agent k's real transition at t, a state drawn from k's belief
given its own action-observation history ``tau^k_t`` *when the partner's past play is pi_0*
(uniform random play), never the partner's actual policy: that is what keeps OBL from reading
conventions into messages. Where the env cannot give that belief exactly, it is learned, as Hu
et al. train theirs on the blueprint's own games. Here, per agent k, a small LSTM
(:class:`BeliefNet`) reads k's observation and its own previous action (one-hot) at each step
and gives a categorical over the partner's private part of the state (the channel protocol's
:meth:`~sb3_ctd.channel.protocol.ExactBelief.private`), trained by cross-entropy.

**The training data are pi_0 games.** Each env's state at the start of its real episodes is kept;
every few finished episodes a batch of them is rolled forward with the env's simulator
(:func:`simulate_pi0`), agent k playing its own pi_1 (Boltzmann over its online Q, as OBL's
fictitious partner does) and the partner uniform random. The targets are the partner's real
private parts in those games, so the model estimates ``p(private | tau^k, partner plays pi_0)``,
what the exact belief computes. Training it on the real replay would learn the posterior under
the partner's *learned* policy instead, which reads the conventions into the messages that OBL
exists to avoid. k's own policy need not be pi_0: the posterior given tau^k does not depend on it
(k's actions are part of tau^k), only which histories are covered does, and pi_1 covers those the
learner visits.

The model is trained on the env's own states only, so it learns to give no mass to values that
are no state (walls); the env maps any value it is given to a state it can step
(:meth:`~sb3_ctd.channel.protocol.ExactBelief.with_private`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, cast

import numpy as np
import torch as th
from torch import nn

from sb3_ctd.channel.protocol import AGENTS, ExactBelief
from sb3_ctd.channel.sampling import sample_categorical

#: pi_1 of agent k in a simulated game: ``(observations (n, d), recurrent state or None at the
#: start) -> (actions (n,), recurrent state)``.
Actor = Callable[[np.ndarray, Any], tuple[np.ndarray, Any]]


@dataclass(frozen=True)
class BeliefSettings:
    """The learned belief's settings (OBL's ``belief_kwargs``).

    :param hidden_size: the LSTM's hidden size of each agent's model.
    :param learning_rate: Adam's learning rate (the belief's own optimizer).
    :param train_freq: simulate and update every this many finished real episodes (over all envs).
    :param n_simulated: pi_0 games simulated per agent each time.
    :param gradient_steps: cross-entropy updates each time (both agents' losses summed).
    :param batch_size: simulated games per update and agent.
    :param buffer_size: the simulated games kept per agent, and the episode-start states kept.
    """

    hidden_size: int = 64
    learning_rate: float = 3e-3
    train_freq: int = 2
    n_simulated: int = 16
    gradient_steps: int = 4
    batch_size: int = 32
    buffer_size: int = 2000

    @classmethod
    def of(cls, kwargs: dict[str, Any] | None) -> BeliefSettings:
        """The settings of ``kwargs`` (OBL's ``belief_kwargs``), refused in one line if unknown or
        out of range."""
        kwargs = dict(kwargs or {})
        names = [f.name for f in fields(cls)]
        unknown = sorted(set(kwargs) - set(names))
        if unknown:
            raise ValueError(f"belief_kwargs: unknown {unknown}; known: {names}")
        settings = cls(**kwargs)
        for name in names:
            value = getattr(settings, name)
            integer = name != "learning_rate"
            if (integer and (isinstance(value, bool) or not isinstance(value, int))) or not value > 0:
                kind = "an int" if integer else "a number"
                raise ValueError(f"belief_kwargs: {name} must be {kind} > 0, got {value!r}")
        return settings


class BeliefNet(nn.Module):
    """One agent's belief: an LSTM over ``[observation, previous own action one-hot]`` and a
    linear head to the logits of the partner's private part. Time-major, as the C-Net."""

    def __init__(self, obs_dim: int, n_actions: int, n_private: int, hidden_size: int = 64):
        super().__init__()
        self.n_actions = n_actions
        self.lstm = nn.LSTM(obs_dim + n_actions, hidden_size)
        self.head = nn.Linear(hidden_size, n_private)

    def inputs(self, obs: th.Tensor, prev_actions: th.Tensor) -> th.Tensor:
        """``[obs, one_hot(prev_actions)]``; a previous action of -1 (none: the first step) is zeros."""
        one_hot = nn.functional.one_hot(prev_actions.clamp(min=0), self.n_actions).to(obs.dtype)
        return th.cat([obs, one_hot * (prev_actions >= 0).unsqueeze(-1).to(obs.dtype)], dim=-1)

    def forward(
        self, obs: th.Tensor, prev_actions: th.Tensor, state: tuple[th.Tensor, th.Tensor] | None = None
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """Logits ``(T, B, n_private)`` and the LSTM state for ``obs (T, B, d)``, ``prev_actions (T, B)``."""
        features, state = self.lstm(self.inputs(obs, prev_actions), state)
        return self.head(features), state

    def step(
        self, obs: th.Tensor, prev_actions: th.Tensor, state: tuple[th.Tensor, th.Tensor]
    ) -> tuple[th.Tensor, tuple[th.Tensor, th.Tensor]]:
        """One step of :meth:`forward` without the time axis (``obs (B, d)``, ``state`` each
        ``(B, hidden)``), through the LSTM cell kernel (cheaper on the CPU)."""
        lstm = self.lstm
        weights = (lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0)
        h, c = th.lstm_cell(self.inputs(obs, prev_actions), state, *cast(tuple[th.Tensor, ...], weights))
        return self.head(h), (h, c)


class LearnedBelief(nn.Module):
    """Both agents' :class:`BeliefNet` (``nets[agent]``), with their optimizer as ``optimizer``
    (set by the learner, saved with the model as ``belief_model.optimizer``).

    :param obs_dims: each agent's observation size ``(sender, receiver)``.
    :param n_actions: each agent's number of actions.
    :param n_private: each agent's number of values of the partner's private part (``n_private(k)``).
    """

    optimizer: th.optim.Optimizer

    def __init__(
        self,
        obs_dims: tuple[int, int],
        n_actions: tuple[int, int],
        n_private: tuple[int, int],
        hidden_size: int,
    ):
        super().__init__()
        self.nets = nn.ModuleDict(
            {a: BeliefNet(obs_dims[k], n_actions[k], n_private[k], hidden_size) for k, a in enumerate(AGENTS)}
        )

    def net(self, agent_index: int) -> BeliefNet:
        """Agent ``agent_index``'s model."""
        net = self.nets[AGENTS[agent_index]]
        assert isinstance(net, BeliefNet)
        return net

    @property
    def device(self) -> th.device:
        return next(self.parameters()).device

    def history_probabilities(
        self, agent_index: int, obs: np.ndarray, prev_actions: np.ndarray
    ) -> np.ndarray:
        """The categorical at every step of whole histories, ``(B, T, n_private)``, for agent
        ``agent_index``'s observations ``(B, T, d)`` and previous own actions ``(B, T)`` (-1 first)."""
        with th.no_grad():
            o = th.as_tensor(obs, dtype=th.float32, device=self.device).transpose(0, 1)
            a = th.as_tensor(prev_actions, dtype=th.long, device=self.device).transpose(0, 1)
            logits, _ = self.net(agent_index)(o, a)
        return th.softmax(logits, -1).transpose(0, 1).cpu().numpy()

    def loss(
        self, agent_index: int, obs: th.Tensor, prev_actions: th.Tensor, targets: th.Tensor, mask: th.Tensor
    ) -> th.Tensor:
        """Cross-entropy of the partner's private parts ``targets`` on the steps in ``mask``
        (all ``(B, T, ...)``, batch-first as the store gives them)."""
        logits, _ = self.net(agent_index)(obs.transpose(0, 1), prev_actions.transpose(0, 1))
        ce = nn.functional.cross_entropy(logits.flatten(0, 1), targets.t().flatten(), reduction="none")
        weights = mask.transpose(0, 1).flatten().float()
        return (ce * weights).sum() / weights.sum().clamp(min=1.0)


def simulate_pi0(
    belief: ExactBelief,
    states: Any,
    agent_index: int,
    act: Actor,
    n_partner_actions: int,
    horizon: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Games from the batch ``states`` (episode starts) in which agent ``agent_index`` plays ``act``
    (its pi_1) and the partner uniform random (pi_0), up to ``horizon`` steps.

    :return: per game and step, batch-first ``(n, horizon, ...)``: the agent's observations, its
        previous own action (-1 at the first step), the partner's private part (the targets) and
        a mask of the steps before the game's end.
    """
    n = len(belief.private(states, agent_index))
    obs, prev, targets, mask = [], [], [], []
    alive = np.ones(n, dtype=bool)
    last = np.full(n, -1, dtype=np.int64)
    recurrent: Any = None
    for _ in range(horizon):
        observation = belief.observe(states, agent_index)
        obs.append(observation)
        prev.append(last)
        targets.append(belief.private(states, agent_index))
        mask.append(alive.copy())
        own, recurrent = act(observation, recurrent)
        partner = rng.integers(0, n_partner_actions, size=n)
        sender, receiver = (own, partner) if agent_index == 0 else (partner, own)
        states, _, ends = belief.step(states, sender, receiver, rng)
        alive &= ~ends
        last = np.asarray(own, dtype=np.int64)
        if not alive.any():
            break
    pad = horizon - len(obs)
    arrays = [np.stack(x, axis=1) for x in (obs, prev, targets, mask)]
    if pad:
        arrays = [np.concatenate([x, np.zeros((n, pad, *x.shape[2:]), x.dtype)], axis=1) for x in arrays]
    return arrays[0].astype(np.float32), arrays[1], arrays[2], arrays[3]


class BeliefReplay:
    """The simulated games of each agent (a ring of ``capacity`` games), sampled for updates."""

    def __init__(self, capacity: int, horizon: int, obs_dims: tuple[int, int]) -> None:
        self.capacity = capacity
        self.data: list[dict[str, np.ndarray]] = [
            {
                "obs": np.zeros((capacity, horizon, dim), dtype=np.float32),
                "prev": np.zeros((capacity, horizon), dtype=np.int64),
                "targets": np.zeros((capacity, horizon), dtype=np.int64),
                "mask": np.zeros((capacity, horizon), dtype=bool),
            }
            for dim in obs_dims
        ]
        self.pos = [0, 0]
        self.size = [0, 0]

    def add(self, agent_index: int, *game: np.ndarray) -> None:
        """Store ``(obs, prev, targets, mask)`` of :func:`simulate_pi0`, the oldest games overwritten."""
        game = tuple(values[-self.capacity :] for values in game)
        rows = (self.pos[agent_index] + np.arange(len(game[0]))) % self.capacity
        for name, values in zip(("obs", "prev", "targets", "mask"), game):
            self.data[agent_index][name][rows] = values
        self.pos[agent_index] = int((rows[-1] + 1) % self.capacity)
        self.size[agent_index] = min(self.capacity, self.size[agent_index] + len(game[0]))

    def sample(
        self, agent_index: int, batch_size: int, rng: np.random.Generator, device: th.device
    ) -> tuple[th.Tensor, ...]:
        """``batch_size`` stored games of agent ``agent_index`` (uniformly, with replacement) as
        tensors, cut after the last step any of them has."""
        rows = rng.integers(0, self.size[agent_index], size=batch_size)
        data = self.data[agent_index]
        horizon = int(np.flatnonzero(data["mask"][rows].any(axis=0)).max(initial=0)) + 1
        return tuple(th.as_tensor(array[rows, :horizon], device=device) for array in data.values())


class LearnedBeliefTracker:
    """The channel protocol's :class:`~sb3_ctd.channel.protocol.BeliefTracker` of a learned belief,
    for ``n_envs`` envs: each agent's LSTM state along each env's real episode.

    Per real step: :meth:`start` (the envs whose episode begins), then :meth:`sample` for any
    agent (the model's categorical after the real observation ``belief.observe(states, k)``), then
    :meth:`advance` with the joint actions taken (fed as the previous actions next step).
    """

    def __init__(self, model: LearnedBelief, belief: ExactBelief, n_envs: int) -> None:
        self.model, self.belief = model, belief
        hidden = model.net(0).lstm.hidden_size
        zeros = th.zeros(n_envs, hidden, device=model.device)
        self.state = [(zeros, zeros.clone()) for _ in AGENTS]
        self.prev = [np.full(n_envs, -1, dtype=np.int64) for _ in AGENTS]
        self._pending: list[tuple[np.ndarray, tuple[th.Tensor, th.Tensor]] | None] = [None, None]

    def start(self, episode_starts: np.ndarray) -> None:
        """Forget the history of the envs whose episode starts now (``(n_envs,)`` bool)."""
        starts = np.asarray(episode_starts, dtype=bool)
        if not starts.any():
            return
        keep = th.as_tensor(~starts, dtype=th.float32, device=self.model.device).view(-1, 1)
        self.state = [(h * keep, c * keep) for h, c in self.state]
        for prev in self.prev:
            prev[starts] = -1
        self._pending = [None, None]

    def probabilities(self, agent_index: int, states: Any) -> np.ndarray:
        """The model's categorical for each env's real history up to ``states``, ``(n_envs, n_private)``."""
        pending = self._pending[agent_index]
        if pending is None:
            obs = self.belief.observe(states, agent_index)
            with th.no_grad():
                o = th.as_tensor(obs, dtype=th.float32, device=self.model.device)
                a = th.as_tensor(self.prev[agent_index], device=self.model.device)
                logits, state = self.model.net(agent_index).step(o, a, self.state[agent_index])
            pending = (th.softmax(logits, -1).cpu().numpy(), state)
            self._pending[agent_index] = pending
        return pending[0]

    def sample(self, agent_index: int, states: Any, rng: np.random.Generator) -> Any:
        drawn = sample_categorical(self.probabilities(agent_index, states), rng)
        return self.belief.with_private(states, agent_index, drawn)

    def advance(self, states: Any, actions: np.ndarray) -> None:
        for k in range(len(AGENTS)):
            self.probabilities(k, states)  # the step's state, where no draw needed it
            pending = self._pending[k]
            assert pending is not None
            self.state[k] = pending[1]
            self.prev[k] = np.asarray(actions[:, k], dtype=np.int64).copy()
        self._pending = [None, None]
