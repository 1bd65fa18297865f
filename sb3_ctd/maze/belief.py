"""Exact beliefs under pi_0 = uniform random play, for off-belief learning (OBL).

OBL (Hu et al. 2021) needs, for agent i's real transition at time t, a
fictitious state s'_t drawn from ``P(s_t | tau^i_t, pi_0)``, where pi_0 plays each of the 7 actions
with probability 1/7 for both agents. In PBMaze that belief is a small hidden Markov model over one
room, filtered exactly here from the core's tables (``Maze.sender_next``, ``receiver_next``,
``p_deliver``, ``is_exit``): nothing about moves or the channel is re-derived.

**Receiver as learner** (hidden: the goal g and the sender's cell S_t). The receiver knows its own
cells R_0..R_t and the tokens o_1..o_t (o_{k+1} is the token the sender's action at k produced). Under
pi_0 the hint's sign is a fair coin independent of the goal, so ``p(g, S_t | tau) = 1/2 alpha_t(S_t)``.
The token reveals something about the sender's *action* at k, and that action also moves the sender
(a HINT leaves it in place), so evidence and motion do not factorise into "likelihood of S_k, then
the random-walk kernel": the filter runs on the joint transition-emission kernel

    M[r, o][c, c'] = P(S_{k+1} = c', o_{k+1} = o | S_k = c, R_k = r)
                   = 1/7 sum_a 1[sender_next[c, a] = c'] P(o | c, r, a)        (P from p_deliver)
    alpha_0 = delta(sender start)
    alpha_{k+1}(c') = sum_c alpha_k(c) M[R_k, o_{k+1}][c, c'] / Z_{k+1}

Off the receiver's booth ``P(o = 0 | c, r, a) = 1`` and M is the random-walk kernel K_s; on it a
non-zero token puts all mass on functional booths that could deliver (noise < 1), weighted by
``1 - noise``, and keeps them in place. (Update-then-predict with the plain K_s gets p(S_k) right but
p(S_{k+1}) wrong: after a token from SPBMaze's booth it keeps 1/7 on the corridor, where the truth
is 0.)

The pair, the sender's last action and its whole path follow by backward sampling (the future
tokens depend on S_{k-1} only through S_k):

    p(S_{t-1} = c, S_t = c' | tau) = alpha_{t-1}(c) M[R_{t-1}, o_t][c, c'] / Z_t
    p(a_{t-1} = a | c, c', tau)    ∝ 1[sender_next[c, a] = c'] P(o_t | c, R_{t-1}, a)
    p(S_{k-1} = c | S_k = c', tau) ∝ alpha_{k-1}(c) M[R_{k-1}, o_k][c, c']          (k <= t)

The sender-as-partner acts on its own history (cells and actions, plus the goal), so faking it
needs more than S_t: the pair gives its last step, :func:`sample_sender_histories` the exact whole.

**Sender as learner** (hidden: the receiver's cell R_t and the receiver's current token o_t). The
sender's observations never depend on the receiver; its only evidence is that the episode is still
running, i.e. the receiver's walk has not entered an exit (the survival filter):

    K_r[r, r'] = 1/7 #{a : receiver_next[r, a] = r'},   alive = ~is_exit
    beta_0 = delta(receiver start),   beta_{k+1}(r') = alive(r') sum_r beta_k(r) K_r[r, r'] / Z

It depends on t only, so it is computed once per maze. The receiver's token o_t is hidden from the
sender too and depends on where the receiver stood at t-1, so the sender's fictitious state needs
the pair ``p(R_{t-1}, R_t | alive) ∝ beta_{t-1}(R_{t-1}) K_r[R_{t-1}, R_t] alive(R_t)`` and then the
core's delivery law for the sender's *real* action at t-1 (OBL conditions on i's own actions).

Conditioning and limits: rewards are not part of an agent's action-observation history (the
paper's Dec-POMDP), so hint costs and the intermediate reward are not evidence. The belief is for
one decoy layout (decoys change the sender's walls): with ``reinit_decoys`` pass the episode's
``Maze``. Beliefs are needed for the non-terminal steps only; the filters are exact up to and
including the final observation. Everything is numpy, batched over arbitrary leading dimensions
(one Python loop over time for whole episodes), and the kernels are kept per ``Maze`` object
(:func:`belief_tables`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sb3_ctd.channel.sampling import RngLike, sample_categorical, uniforms
from sb3_ctd.maze.cache import per_maze
from sb3_ctd.maze.core import ACTION_TOKEN, N_ACTIONS, Maze, MazeState

#: Column of a token value in the core's token order ``TOKEN_VALUES = (0, -1, +1)``, indexed by token + 1.
_TOKEN_COLUMN = np.array([1, 0, 2])


# ---------------------------------------------------------------------------------------- tables
@dataclass(frozen=True, eq=False)
class BeliefTables:
    """The pi_0 kernels of one maze (one decoy layout), built from the core's tables.

    ``P(o_{k+1} | S_k, R_k, sender action)`` is not repeated here: it is the maze's
    ``tables.token_probabilities``.
    """

    sender_transition: np.ndarray  # float [nR, 3, nS, nS]: M[r, o][c, c'] (token columns (0, -1, +1))
    receiver_kernel: np.ndarray  # float [nR, nR]: K_r
    survival: np.ndarray  # float [limit + 1, nR]: beta_t, the sender's belief
    receiver_pairs: np.ndarray  # float [limit + 1, nR, nR]: p(R_{t-1}, R_t | alive at t); row 0 unused


@per_maze
def belief_tables(maze: Maze) -> BeliefTables:
    """The kernels the filters use: :func:`compile_belief_tables`, once per maze."""
    return compile_belief_tables(maze)


def _one_hot_next(next_table: np.ndarray) -> np.ndarray:
    """``[n, 7, n]`` indicator of ``next_table[c, a] == c'``."""
    n = next_table.shape[0]
    return next_table[:, :, None] == np.arange(n)[None, None, :]


def compile_belief_tables(maze: Maze) -> BeliefTables:
    """Build the pi_0 kernels of ``maze`` (use :func:`belief_tables`, which keeps them per maze)."""
    n_r = maze.n_receiver_cells
    step_token = maze.tables.token_probabilities  # [nS, nR, 7, 3]
    moves = _one_hot_next(maze.sender_next).astype(float)  # [nS, 7, nS]
    transition = np.einsum("crao,cad->rocd", step_token, moves) / N_ACTIONS

    kernel = _one_hot_next(maze.receiver_next).mean(axis=1)  # [nR, nR]
    alive = ~maze.is_exit
    limit = maze.config.episode_limit
    survival = np.zeros((limit + 1, n_r))
    survival[0, maze.receiver_start] = 1.0
    pairs = np.zeros((limit + 1, n_r, n_r))
    for t in range(1, limit + 1):
        joint = survival[t - 1][:, None] * kernel * alive[None, :]
        pairs[t] = joint / joint.sum()
        survival[t] = pairs[t].sum(axis=0)
    arrays = dict(
        sender_transition=transition,
        receiver_kernel=kernel,
        survival=survival,
        receiver_pairs=pairs,
    )
    for a in arrays.values():
        a.setflags(write=False)
    return BeliefTables(**arrays)


# ---------------------------------------------------------------------------------------- sampling
def sample_goals(shape: tuple[int, ...] | int, rng: RngLike) -> np.ndarray:
    """Fictitious goals: uniform under pi_0 for the receiver (``u >= 1/2`` is DOWN for uniforms)."""
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    return (uniforms(rng, shape) >= 0.5).astype(np.int64)


# ---------------------------------------------------------------------------------------- receiver's belief
def _token_column(token: np.ndarray) -> np.ndarray:
    token = np.asarray(token)
    if token.size and (token.min() < -1 or token.max() > 1):
        raise ValueError("tokens must be in {-1, 0, +1}")
    return _TOKEN_COLUMN[token.astype(np.int64) + 1]


def _normalise(joint: np.ndarray, axes: tuple[int, ...], what: str) -> np.ndarray:
    z = joint.sum(axis=axes, keepdims=True)
    if np.any(z <= 0.0):
        raise ValueError(f"{what}: the observations are impossible under pi_0 for this maze (layout?)")
    return joint / z


def receiver_belief_init(maze: Maze, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
    """``alpha_0 [*batch_shape, nS]``: the sender is on its start cell."""
    alpha = np.zeros((*batch_shape, maze.n_sender_cells))
    alpha[..., maze.sender_start] = 1.0
    return alpha


def sender_pair_posterior(
    maze: Maze, alpha_prev: np.ndarray, receiver_prev: np.ndarray, token: np.ndarray
) -> np.ndarray:
    """``p(S_{t-1}, S_t | tau^R_t) [..., nS, nS]`` from ``alpha_{t-1} [..., nS]``, ``R_{t-1} [...]``
    and the token ``o_t [...]`` observed at t."""
    m = belief_tables(maze).sender_transition[np.asarray(receiver_prev), _token_column(token)]
    return _normalise(np.asarray(alpha_prev)[..., :, None] * m, (-2, -1), "receiver belief")


def receiver_belief_step(
    maze: Maze, alpha: np.ndarray, receiver_cell: np.ndarray, next_token: np.ndarray
) -> np.ndarray:
    """Advance the receiver's belief over the sender's cell from t to t+1 (the incremental form).

    :param alpha: ``alpha_t [..., nS]``.
    :param receiver_cell: the receiver's cell ``R_t [...]`` (where it stood when the token was sent).
    :param next_token: the token ``o_{t+1} [...]`` in the receiver's observation at t+1.
    :return: ``alpha_{t+1} [..., nS]``.
    """
    return sender_pair_posterior(maze, alpha, receiver_cell, next_token).sum(axis=-2)


def receiver_belief(
    maze: Maze, receiver_cells: np.ndarray, tokens: np.ndarray, lengths: np.ndarray | None = None
) -> np.ndarray:
    """Filtered ``alpha [B, T+1, nS]``: p(sender cell at t | receiver's history up to t, incl. o_t).

    :param receiver_cells: ``R_0..R_T [B, T+1]``.
    :param tokens: ``o_0..o_T [B, T+1]`` (``o_0`` is ignored: nothing was sent before the start).
    :param lengths: steps taken in each episode ``[B]`` (default T). Rows after ``lengths[b]`` repeat
        the last one so that batched sampling never fails; mask them.
    """
    receiver_cells = np.asarray(receiver_cells, dtype=np.int64)
    tokens = np.asarray(tokens)
    if receiver_cells.ndim != 2 or tokens.shape != receiver_cells.shape:
        raise ValueError(
            f"receiver_cells and tokens must be [B, T+1], got {receiver_cells.shape}, {tokens.shape}"
        )
    b, t1 = receiver_cells.shape
    lengths = np.full(b, t1 - 1) if lengths is None else np.asarray(lengths, dtype=np.int64)
    if lengths.shape != (b,) or lengths.min(initial=0) < 0 or lengths.max(initial=0) > t1 - 1:
        raise ValueError(f"lengths must be [B] in [0, T], got {lengths}")
    alpha = np.empty((b, t1, maze.n_sender_cells))
    alpha[:, 0] = receiver_belief_init(maze, (b,))
    for k in range(t1 - 1):
        valid = k < lengths
        # Padded steps are fed a zero token (always possible) and then discarded.
        step = receiver_belief_step(
            maze, alpha[:, k], np.where(valid, receiver_cells[:, k], 0), np.where(valid, tokens[:, k + 1], 0)
        )
        alpha[:, k + 1] = np.where(valid[:, None], step, alpha[:, k])
    return alpha


def sender_action_posterior(
    maze: Maze, prev: np.ndarray, cell: np.ndarray, receiver_prev: np.ndarray, token: np.ndarray
) -> np.ndarray:
    """``p(a_{t-1} | S_{t-1}, S_t, R_{t-1}, o_t) [..., 7]``: the sender's last action under pi_0."""
    prev, cell, receiver_prev = np.asarray(prev), np.asarray(cell), np.asarray(receiver_prev)
    column = _token_column(token)[..., None]
    p_token = maze.tables.token_probabilities[
        prev[..., None], receiver_prev[..., None], np.arange(N_ACTIONS), column
    ]
    moves = maze.sender_next[prev] == cell[..., None]
    return _normalise(p_token * moves, (-1,), "sender action")


def sample_sender_cells(alpha: np.ndarray, rng: RngLike) -> np.ndarray:
    """Fictitious sender cells ``[...]`` from ``alpha [..., nS]``."""
    return sample_categorical(alpha, rng)


def sample_sender_cell_pairs(
    maze: Maze, alpha_prev: np.ndarray, receiver_prev: np.ndarray, token: np.ndarray, rng: RngLike
) -> tuple[np.ndarray, np.ndarray]:
    """``(S_{t-1}, S_t)`` drawn jointly from :func:`sender_pair_posterior` (t >= 1); the marginal of
    ``S_t`` is ``alpha_t``. Uniforms: one per pair, shape ``[...]``."""
    joint = sender_pair_posterior(maze, alpha_prev, receiver_prev, token)
    flat = sample_categorical(joint.reshape(*joint.shape[:-2], -1), rng)
    return flat // maze.n_sender_cells, flat % maze.n_sender_cells


def sample_sender_actions(
    maze: Maze, prev: np.ndarray, cell: np.ndarray, receiver_prev: np.ndarray, token: np.ndarray, rng: RngLike
) -> np.ndarray:
    """The sender's fictitious action at t-1 given its pair of cells and the token it caused."""
    return sample_categorical(sender_action_posterior(maze, prev, cell, receiver_prev, token), rng)


def sample_sender_histories(
    maze: Maze,
    alpha: np.ndarray,
    receiver_cells: np.ndarray,
    tokens: np.ndarray,
    rng: np.random.Generator,
    lengths: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Whole fictitious sender histories, one ending at every t (forward filter, backward sampling).

    For each episode b and end time t, draws ``S_0..S_t`` and ``a_0..a_{t-1}`` from
    ``p(. | tau^R_t)``: the exact partner history of OBL (the pair is its last step).

    :param alpha: the output of :func:`receiver_belief` ``[B, T+1, nS]`` for these inputs.
    :param lengths: as in :func:`receiver_belief`; histories ending after ``lengths[b]`` are not drawn.
    :return: ``cells [B, T+1 (end t), T+1 (k)]`` and ``actions [B, T+1, T]``, -1 where ``k > t`` or
        ``t > lengths[b]``.
    """
    alpha = np.asarray(alpha)
    b, t1, n_s = alpha.shape
    receiver_cells, tokens = np.asarray(receiver_cells), np.asarray(tokens)
    lengths = np.full(b, t1 - 1) if lengths is None else np.asarray(lengths, dtype=np.int64)
    tables = belief_tables(maze)
    ends = np.broadcast_to(np.arange(t1), (b, t1))
    drawn = ends <= lengths[:, None]
    cells = np.full((b, t1, t1), -1, dtype=np.int64)
    actions = np.full((b, t1, max(t1 - 1, 0)), -1, dtype=np.int64)
    current = sample_categorical(alpha, rng)  # [B, T+1]: S_t for each end t
    cells[:, np.arange(t1), np.arange(t1)] = np.where(drawn, current, -1)
    for k in range(t1 - 1, 0, -1):  # draw S_{k-1} given S_k for every history with end t >= k
        active = (ends >= k) & drawn
        m = tables.sender_transition[receiver_cells[:, k - 1], _token_column(tokens[:, k])]  # [B, nS, nS]
        column = m[np.arange(b)[:, None, None], np.arange(n_s), current[..., None]]  # [B, T+1, nS]
        weights = alpha[:, k - 1][:, None, :] * column
        weights = np.where(active[..., None], weights, 1.0)  # inactive rows: any valid distribution
        prev = sample_categorical(weights, rng)
        act = sample_sender_actions(
            maze,
            np.where(active, prev, maze.sender_start),
            np.where(active, current, maze.sender_start),
            np.where(active, receiver_cells[:, k - 1, None], 0),
            np.where(active, tokens[:, k, None], 0),
            rng,
        )
        cells[:, :, k - 1] = np.where(active, prev, cells[:, :, k - 1])
        actions[:, :, k - 1] = np.where(active, act, -1)
        current = np.where(active, prev, current)
    return cells, actions


# ---------------------------------------------------------------------------------------- sender's belief
def sender_belief(maze: Maze, horizon: int | None = None) -> np.ndarray:
    """``beta [horizon+1, nR]``: p(receiver cell at t | episode still running at t), the sender's
    belief at every t (default horizon: the episode limit). The same for every episode of the maze."""
    survival = belief_tables(maze).survival
    if horizon is None:
        return survival
    if horizon > survival.shape[0] - 1:
        raise ValueError(f"horizon {horizon} exceeds the episode limit {survival.shape[0] - 1}")
    return survival[: horizon + 1]


def _check_t(maze: Maze, t: np.ndarray, low: int) -> np.ndarray:
    t = np.asarray(t, dtype=np.int64)
    if t.size and (t.min() < low or t.max() > maze.config.episode_limit):
        raise ValueError(f"t must be in [{low}, {maze.config.episode_limit}]")
    return t


def receiver_pair_posterior(maze: Maze, t: np.ndarray) -> np.ndarray:
    """``p(R_{t-1}, R_t | episode running at t) [..., nR, nR]`` for ``t [...] >= 1``."""
    return belief_tables(maze).receiver_pairs[_check_t(maze, t, 1)]


def sample_receiver_cells(maze: Maze, t: np.ndarray, rng: RngLike) -> np.ndarray:
    """Fictitious receiver cells ``[...]`` at times ``t [...]`` from the survival filter."""
    return sample_categorical(belief_tables(maze).survival[_check_t(maze, t, 0)], rng)


def sample_receiver_cell_pairs(maze: Maze, t: np.ndarray, rng: RngLike) -> tuple[np.ndarray, np.ndarray]:
    """``(R_{t-1}, R_t)`` drawn jointly given survival to t (t >= 1); one uniform per pair."""
    joint = receiver_pair_posterior(maze, t)
    flat = sample_categorical(joint.reshape(*joint.shape[:-2], -1), rng)
    return flat // maze.n_receiver_cells, flat % maze.n_receiver_cells


def sample_receiver_tokens(
    maze: Maze, sender_prev: np.ndarray, sender_action: np.ndarray, receiver_prev: np.ndarray, rng: RngLike
) -> np.ndarray:
    """The receiver's token at t (int8) caused by the sender's real action at t-1 from its real cell,
    had the receiver stood on ``receiver_prev``: the core's rule (delivered when ``u < p_deliver``)."""
    sender_action = np.asarray(sender_action)
    p = maze.p_deliver[np.asarray(sender_prev), np.asarray(receiver_prev), sender_action]
    return (ACTION_TOKEN[sender_action] * (uniforms(rng, p.shape) < p)).astype(np.int8)


def receiver_action_posterior(maze: Maze, prev: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """``p(a_{t-1} | R_{t-1}, R_t) [..., 7]``: uniform over the receiver's actions making that move."""
    moves = maze.receiver_next[np.asarray(prev)] == np.asarray(cell)[..., None]
    return _normalise(moves.astype(float), (-1,), "receiver action")


# ---------------------------------------------------------------------------------------- fictitious states
def fictitious_states_for_receiver(
    maze: Maze,
    state: MazeState,
    alpha_prev: np.ndarray,
    receiver_prev: np.ndarray,
    rng: np.random.Generator,
) -> tuple[MazeState, np.ndarray, np.ndarray]:
    """s'_t for the receiver as OBL learner: its own cell, token and t are real; goal and sender drawn.

    :param state: the real states at t (any batch shape; ``state.t``, ``state.receiver``, ``state.token``).
    :param alpha_prev: ``alpha_{t-1} [..., nS]`` (ignored where t = 0).
    :param receiver_prev: ``R_{t-1} [...]`` (ignored where t = 0).
    :return: ``(s'_t, S'_{t-1}, a'_{t-1})``, the last two the sender-as-partner's last step (-1 at t = 0).
    """
    t = np.asarray(state.t)
    first = t == 0
    alpha_prev = np.where(first[..., None], receiver_belief_init(maze, t.shape), alpha_prev)
    receiver_prev = np.where(first, maze.receiver_start, receiver_prev)
    token = np.where(first, 0, state.token)
    prev, cell = sample_sender_cell_pairs(maze, alpha_prev, receiver_prev, token, rng)
    action = sample_sender_actions(maze, prev, cell, receiver_prev, token, rng)
    cell = np.where(first, maze.sender_start, cell)
    fict = MazeState(cell, np.asarray(state.receiver), sample_goals(t.shape, rng), np.asarray(state.token), t)
    return fict, np.where(first, -1, prev), np.where(first, -1, action)


def fictitious_states_for_sender(
    maze: Maze,
    state: MazeState,
    sender_prev: np.ndarray,
    sender_action_prev: np.ndarray,
    rng: np.random.Generator,
) -> tuple[MazeState, np.ndarray, np.ndarray]:
    """s'_t for the sender as OBL learner: its cell, goal and t are real; receiver cell and token drawn.

    :param sender_prev: the sender's real cell at t-1 ``[...]`` (ignored where t = 0).
    :param sender_action_prev: its real action at t-1 ``[...]`` (ignored where t = 0).
    :return: ``(s'_t, R'_{t-1}, a'_{t-1})``, the last two the receiver-as-partner's last step (-1 at t = 0).
    """
    t = np.asarray(state.t)
    first = t == 0
    prev, cell = sample_receiver_cell_pairs(maze, np.maximum(t, 1), rng)
    prev = np.where(first, maze.receiver_start, prev)
    cell = np.where(first, maze.receiver_start, cell)
    token = sample_receiver_tokens(
        maze, np.where(first, 0, sender_prev), np.where(first, 0, sender_action_prev), prev, rng
    )
    action = sample_categorical(receiver_action_posterior(maze, prev, np.where(first, prev, cell)), rng)
    fict = MazeState(np.asarray(state.sender), cell, np.asarray(state.goal), np.where(first, 0, token), t)
    return fict, np.where(first, -1, prev), np.where(first, -1, action)
