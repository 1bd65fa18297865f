"""The channel protocol: the one interface between a cheap-talk env and the learners.

A cheap-talk env has two agents, a *sender* and a *receiver* (:data:`AGENTS`, the keys of its
``Dict`` observation and the order of its ``MultiDiscrete`` joint action), and a channel: some
of the sender's actions (:attr:`ChannelProtocol.message_actions`) send a token that, where the
channel works, the receiver hears in a *token slot* of its flat observation: ``token_width``
entries from :attr:`ChannelProtocol.token_index`, all 0 when nothing is heard. A one-entry slot
carries -1 or +1 for the first or second of two message actions (PBMaze); a wider one carries
the one-hot of the message action sent (MPE's speaker-listener: three words, three entries).
The env says so through a ``channel`` attribute holding a :class:`ChannelProtocol`; a learner
reads that, what the agents observe and the team reward, nothing else, and reads tokens through
its methods (:meth:`ChannelProtocol.heard`, :meth:`~ChannelProtocol.token_ids`,
:meth:`~ChannelProtocol.with_tokens`), whatever the slot's encoding.

Beyond the channel's shape, an env may offer capabilities, each optional:

- ``mi`` (:class:`MISource`): the exact ``p(token | sender action)`` and MI of a batch of states;
- ``belief`` (:class:`ExactBelief`): an exact belief sampler with a simulator of batches of
  states, for OBL's fictitious steps, and the partner's private part of a state as an index, for
  a learned belief;
- ``simulator`` (:class:`Simulator`): a batched copy of the env's dynamics, from which
  :class:`~sb3_ctd.channel.pseudo_env.PseudoEnvMI` computes the MI of any state by stepping each
  sender action (the paper's pseudo-environment), for an env without an exact ``mi``;
- ``global_state`` (:class:`GlobalState`): a global state vector, for centralised learners;
- ``listener_key`` (:class:`ListenerKey`): a key of the receiver's observation (its position),
  for count-based bonuses.

States are the env's own, opaque to the learners: each env returns its current one from
``simulator_state`` and :meth:`ChannelProtocol.states` stacks those of a VecEnv into the batch
the capabilities take. A learner that needs a capability an env lacks refuses the env when it
is built (:meth:`ChannelProtocol.require`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, overload

import numpy as np
import torch as th

#: The two agents of a cheap-talk env, in the order of its joint actions ``(sender, receiver)``.
AGENTS = ("sender", "receiver")


class MISource(Protocol):
    """The exact channel of a batch of states."""

    def token_tables(self, states: Any) -> np.ndarray:
        """``p(token | sender action)`` of each state, ``(n, n_sender_actions, n_tokens)``; the
        columns are :attr:`ChannelProtocol.token_values` in order."""
        ...

    def mi(self, states: Any) -> np.ndarray:
        """The MI reward of each state, ``(n,)`` bits: I(A^1; O^2) of its token table under a
        uniform sender action."""
        ...


class BeliefTracker(Protocol):
    """Each env's belief over the state given one agent's history, for the envs of one VecEnv."""

    def sample(self, agent_index: int, states: Any, rng: np.random.Generator) -> Any:
        """For each env, a state ``s'_t`` drawn from agent ``agent_index``'s belief given its
        history up to the real state in ``states`` (the partner's past play drawn from OBL's pi_0)."""
        ...

    def advance(self, states: Any, actions: np.ndarray) -> None:
        """Take in the real states ``states`` and the joint actions ``(n, 2)`` taken in them."""
        ...


class ExactBelief(Protocol):
    """An exact belief sampler and the simulator its samples are stepped with.

    A learned belief (OBL's ``belief="learned"``) uses the simulator and three more members: the
    *partner's private part* of a state from agent k's point of view (what k never observes, the
    part its belief is over) as one index, read off a state and written into one, so that a value
    the learned model predicts becomes a state the env can step.
    """

    def tracker(self, n_envs: int) -> BeliefTracker:
        """A fresh tracker for ``n_envs`` envs."""
        ...

    def observe(self, states: Any, agent_index: int) -> np.ndarray:
        """Agent ``agent_index``'s observation of each state, ``(n, obs_dim)`` float32."""
        ...

    def step(
        self, states: Any, sender_actions: np.ndarray, receiver_actions: np.ndarray, rng: np.random.Generator
    ) -> tuple[Any, np.ndarray, np.ndarray]:
        """Step each state with the joint action: ``(next states, rewards (n,), episode ends (n,))``."""
        ...

    def n_private(self, agent_index: int) -> int:
        """How many values the partner's private part of a state takes from agent
        ``agent_index``'s point of view."""
        ...

    def private(self, states: Any, agent_index: int) -> np.ndarray:
        """The partner's private part of each state from agent ``agent_index``'s point of view,
        ``(n,)`` int64 in ``[0, n_private(agent_index))``."""
        ...

    def with_private(self, states: Any, agent_index: int, values: np.ndarray) -> Any:
        """The batch with the partner's private part of each state replaced by ``values`` ``(n,)``
        and everything agent ``agent_index`` knows kept real: ``with_private(states, k,
        private(states, k))`` is ``states``. Every value in range gives a state the simulator can
        step (a value that is no state of a row's env is mapped to one, as the env documents)."""
        ...


class Simulator(Protocol):
    """A batched copy of the env's dynamics over its states.

    A step's chance is given, not drawn: ``uniforms``, one value in [0, 1) per row, is all the
    randomness of the step (a deterministic env ignores it). :attr:`chance_points` stratified
    values ``(j + 0.5) / chance_points`` then integrate the step's chance exactly (or, where no
    such count exists, to the accuracy the env documents).
    """

    @property
    def chance_points(self) -> int:
        """How many stratified uniforms integrate one step's chance (1: deterministic)."""
        ...

    def take(self, states: Any, rows: np.ndarray) -> Any:
        """The batch of the rows ``rows`` (int, repeats allowed) of ``states``."""
        ...

    def step(
        self, states: Any, sender_actions: np.ndarray, receiver_actions: np.ndarray, uniforms: np.ndarray
    ) -> tuple[Any, np.ndarray, np.ndarray]:
        """Each state stepped with its joint action and chance: ``(next states, rewards (n,),
        episode ends (n,))``."""
        ...

    def observe(self, states: Any, agent_index: int) -> np.ndarray:
        """Agent ``agent_index``'s observation of each state, ``(n, obs_dim)`` float32."""
        ...


class GlobalState(Protocol):
    """The global state vector of a batch of states."""

    @property
    def dim(self) -> int:
        """The length of the global state vector."""
        ...

    def of(self, states: Any) -> np.ndarray:
        """``(n, dim)`` float32: the global state of each state."""
        ...

    def after_step(self, states: Any, actions: np.ndarray, infos: Sequence[dict[str, Any]]) -> np.ndarray:
        """``(n, dim)`` float32: the global state each env reached from ``states`` by ``actions``
        (a finished env has already reset: its step's ``infos`` say where it ended)."""
        ...


class ListenerKey(Protocol):
    """A discrete key of the receiver's observation, for counts."""

    @property
    def n_keys(self) -> int:
        """The number of keys."""
        ...

    def __call__(self, receiver_obs: th.Tensor) -> th.Tensor:
        """``(...)`` long in ``[0, n_keys)`` for observations ``(..., obs_dim)``."""
        ...


@dataclass(frozen=True, eq=False)
class ChannelProtocol:
    """What a cheap-talk env tells the learners (see the module's docstring).

    :param n_actions: each agent's number of actions ``(sender, receiver)``.
    :param message_actions: the sender's message actions (at least two), the i-th sending the
        token ``token_values[i + 1]``.
    :param token_index: the first entry of the receiver's flat observation that carries what it
        hears (the token slot).
    :param token_values: what the slot holds, in the order of the token tables' columns (the
        first: nothing heard, all 0): one float per token for a one-entry slot, else one tuple of
        ``token_width`` floats per token.
    :param episode_limit: the most steps an episode has.
    :param identity: what makes two envs the same task (compared with ``==``, saved with a
        model, so that a model refuses an env of another task).
    :param token_width: the token slot's number of entries.
    :param stack: the batch of states of a sequence of the envs' ``simulator_state``.
    :param mi: the MI source, where the env offers one (exact, or the pseudo-environment's).
    :param belief: the exact belief sampler, where the env offers one.
    :param simulator: the batched dynamics, where the env offers them.
    :param global_state: the global state, where the env offers one.
    :param listener_key: a key of the receiver's observation, where the env offers one.
    """

    n_actions: tuple[int, int]
    message_actions: tuple[int, ...]
    token_index: int
    token_values: tuple[Any, ...]
    episode_limit: int
    identity: Any
    token_width: int = 1
    stack: Callable[[Sequence[Any]], Any] | None = None
    mi: MISource | None = None
    belief: ExactBelief | None = None
    simulator: Simulator | None = None
    global_state: GlobalState | None = None
    listener_key: ListenerKey | None = None

    agents = AGENTS

    @property
    def capabilities(self) -> tuple[str, ...]:
        """The names of the capabilities this env offers."""
        names = ("mi", "belief", "simulator", "global_state", "listener_key")
        return tuple(name for name in names if getattr(self, name) is not None)

    def require(self, needed_by: str, *names: str) -> None:
        """Refuse, in one line, an env that lacks one of the capabilities ``names``."""
        missing = [name for name in names if getattr(self, name) is None]
        if missing:
            offered = ", ".join(self.capabilities) or "none"
            raise ValueError(
                f"{needed_by} needs the env's {' and '.join(missing)} capability of the channel "
                f"protocol; this env offers: {offered}"
            )

    def states(self, env: Any) -> Any:
        """The batch of the current states of a VecEnv's envs (their ``simulator_state``)."""
        if self.stack is None:
            raise ValueError("this env offers no simulator states (ChannelProtocol.stack is None)")
        return self.stack(env.get_attr("simulator_state"))

    def __post_init__(self) -> None:
        table = self.token_table
        n_messages = len(self.message_actions)
        if n_messages < 2 or table.shape != (n_messages + 1, self.token_width):
            raise ValueError(
                "a channel needs at least two message actions and a token for each and for silence, "
                f"each token_width={self.token_width} values; got {n_messages} message actions and "
                f"the token values {self.token_values!r}"
            )
        if np.any(table[0] != 0) or not np.all(np.any(table[1:] != 0, axis=-1)):
            raise ValueError(f"the first token value is silence (all 0), and no other: {self.token_values!r}")

    @property
    def token_table(self) -> np.ndarray:
        """``(n_tokens, token_width)`` float32: what the slot holds for each token (row 0: silence)."""
        return np.array(self.token_values, dtype=np.float32).reshape(len(self.token_values), -1)

    @property
    def token_slot(self) -> slice:
        """The entries of the receiver's flat observation that carry what it hears."""
        return slice(self.token_index, self.token_index + self.token_width)

    @property
    def signed(self) -> bool:
        """Whether the slot is one entry holding -1 or +1 (DIAL then sends one real-valued message
        whose sign picks the token); otherwise DIAL's message has one entry per message action."""
        return self.token_width == 1 and len(self.message_actions) == 2

    def heard(self, receiver_obs: th.Tensor | np.ndarray) -> th.Tensor | np.ndarray:
        """Whether each receiver observation ``(..., obs_dim)`` carries a token, ``(...)`` bool."""
        if self.token_width == 1:
            return receiver_obs[..., self.token_index] != 0
        return (receiver_obs[..., self.token_slot] != 0).any(-1)

    @overload
    def token_ids(self, receiver_obs: th.Tensor) -> th.Tensor: ...
    @overload
    def token_ids(self, receiver_obs: np.ndarray) -> np.ndarray: ...
    def token_ids(self, receiver_obs: th.Tensor | np.ndarray) -> th.Tensor | np.ndarray:
        """The token each receiver observation ``(..., obs_dim)`` holds, ``(...)`` int64: its row of
        :attr:`token_table` (0: silence, i + 1: ``message_actions[i]``'s), the nearest where an
        observation's slot holds a value between tokens (DIAL's real-valued messages)."""
        if isinstance(receiver_obs, th.Tensor):
            table = th.as_tensor(self.token_table, dtype=receiver_obs.dtype, device=receiver_obs.device)
            slot = receiver_obs[..., self.token_slot]
            return ((slot[..., None, :] - table) ** 2).sum(-1).argmin(-1)
        slot_np = np.asarray(receiver_obs)[..., self.token_slot]
        return ((slot_np[..., None, :] - self.token_table) ** 2).sum(-1).argmin(-1).astype(np.int64)

    def with_tokens(self, receiver_obs: np.ndarray, token_ids: np.ndarray) -> np.ndarray:
        """A copy of the receiver observations ``(..., obs_dim)`` whose slots hold the tokens
        ``token_ids`` (broadcast against them)."""
        receiver_obs, token_ids = np.asarray(receiver_obs), np.asarray(token_ids)
        shape = np.broadcast_shapes(receiver_obs.shape[:-1], token_ids.shape)
        out = np.broadcast_to(receiver_obs, (*shape, receiver_obs.shape[-1])).copy()
        out[..., self.token_slot] = self.token_table[token_ids]
        return out


def channel_of(env: Any, needed_by: str = "sb3-ctd", identity: Any = None) -> ChannelProtocol:
    """The channel protocol of a (wrapped) env or VecEnv, or a one-line ``ValueError``: when an env
    has none, when a VecEnv's envs are of different tasks, or, with ``identity``, when they are not
    of that task (a model's: build a new model for another one)."""
    try:
        channels = env.get_attr("channel") if hasattr(env, "get_attr") else [env.get_wrapper_attr("channel")]
    except AttributeError:
        channels = [None]
    if not all(isinstance(channel, ChannelProtocol) for channel in channels):
        raise ValueError(
            f"{needed_by} needs a cheap-talk env with a `channel` (sb3_ctd.channel.ChannelProtocol), "
            "e.g. gym.make('sb3_ctd/SPBMaze-v0')"
        )
    first = channels[0]
    other = next((c.identity for c in channels[1:] if c.identity != first.identity), None)
    if other is not None:
        difference = _difference(first.identity, other)
        raise ValueError(f"{needed_by} learns one task: the envs of this VecEnv differ ({difference})")
    if identity is not None and first.identity != identity:
        raise ValueError(
            f"the env differs from the model's ({_difference(identity, first.identity)}): "
            f"{needed_by} learns the task it was built for; build a new model for another one"
        )
    return first


def _difference(a: Any, b: Any) -> str:
    """What differs between two identities, as they describe it (``a.difference(b)``) or in full."""
    difference = getattr(a, "difference", None)
    return difference(b) if callable(difference) else f"{a!r} != {b!r}"
