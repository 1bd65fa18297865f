"""The pi_0 belief against brute-force Bayes over every pi_0 trajectory of small mazes.

The enumeration steps the core's batched ``Maze.step`` with every joint action (49 per step) and both
outcomes of the channel (``drop_uniform`` 0 delivers whenever delivery is possible, 1 never does),
weighted by their exact probabilities, and drops trajectories once the receiver exits. Posteriors are
then sums of trajectory weights grouped by an agent's action-observation history: no recursion.
"""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest

from sb3_ctd.maze import belief as bl
from sb3_ctd.maze.config import Booth, PBMazeConfig
from sb3_ctd.maze.core import N_ACTIONS, Maze, MazeState

HORIZON = 3

SMALL = PBMazeConfig(
    sender_length=3,
    receiver_length=1,
    sender_start=(1, 1),
    receiver_start=(0, 1),  # starts on its booth
    booths=(Booth((2, 1), noise=0.3),),
    receiver_booth=(0, 1),
    decoys=(),
    episode_limit=4,
)
# Two delivering booths (one in an alcove) with different noise, a booth that never delivers, an alcove
# decoy (it opens a wall), and a receiver that has to walk to its booth first.
ALCOVES = PBMazeConfig(
    sender_length=3,
    receiver_length=2,
    sender_start=(1, 1),
    receiver_start=(1, 1),
    booths=(Booth((2, 1), noise=0.3), Booth((1, 0), noise=0.0), Booth((1, 2), noise=1.0)),
    receiver_booth=(0, 1),
    decoys=((0, 2),),
    episode_limit=4,
)
CONFIGS = {"small": SMALL, "alcoves": ALCOVES}


def enumerate_pi0(maze: Maze, horizon: int) -> list[dict[str, np.ndarray]]:
    """Every running pi_0 trajectory after t = 0..horizon steps, with its probability ``w``."""
    goal = np.array([0, 1])
    s0 = maze.reset_state(goal)
    traj = {
        "w": np.full(2, 0.5),
        "goal": goal,
        "S": s0.sender[:, None],
        "R": s0.receiver[:, None],
        "tok": s0.token[:, None].astype(np.int64),
        "a_s": np.zeros((2, 0), np.int64),
        "a_r": np.zeros((2, 0), np.int64),
    }
    out = [traj]
    for t in range(horizon):
        n = len(traj["w"])
        i, a_s, a_r, dropped = (x.ravel() for x in np.meshgrid(*map(np.arange, (n, 7, 7, 2)), indexing="ij"))
        s, r = traj["S"][i, -1], traj["R"][i, -1]
        p = maze.p_deliver[s, r, a_s]
        w = traj["w"][i] * np.where(dropped == 1, 1.0 - p, p) / N_ACTIONS**2
        state = MazeState(s, r, traj["goal"][i], traj["tok"][i, -1].astype(np.int8), np.full(len(i), t))
        res = maze.step(state, a_s, a_r, dropped.astype(float))
        keep = (w > 0) & ~res.terminated
        traj = {
            "w": w[keep],
            "goal": traj["goal"][i][keep],
            "S": np.column_stack([traj["S"][i], res.state.sender])[keep],
            "R": np.column_stack([traj["R"][i], res.state.receiver])[keep],
            "tok": np.column_stack([traj["tok"][i], res.state.token])[keep],
            "a_s": np.column_stack([traj["a_s"][i], a_s])[keep],
            "a_r": np.column_stack([traj["a_r"][i], a_r])[keep],
        }
        out.append(traj)
    return out


def row_ids(rows: np.ndarray) -> np.ndarray:
    """One int64 per row of small ints (mixed radix), so that grouping is a fast 1-d ``np.unique``."""
    rows = rows - rows.min(axis=0)
    radix = rows.max(axis=0) + 1
    assert np.prod(radix.astype(float)) < 2.0**62
    return rows @ np.concatenate([np.cumprod(radix[::-1])[::-1][1:], [1]])


def posterior(keys: np.ndarray, labels: np.ndarray, w: np.ndarray, n_labels: int):
    """Brute-force Bayes: ``p(label | key)`` for every distinct key, and one trajectory index per key."""
    _, first, inv = np.unique(row_ids(keys), return_index=True, return_inverse=True)
    post = np.zeros((len(first), n_labels))
    np.add.at(post, (inv.ravel(), labels), w)
    return post / post.sum(axis=1, keepdims=True), first


def receiver_keys(tr: dict[str, np.ndarray], t: int) -> np.ndarray:
    return np.column_stack([tr["R"][:, : t + 1], tr["tok"][:, 1 : t + 1], tr["a_r"][:, :t]])


def sender_keys(tr: dict[str, np.ndarray], t: int) -> np.ndarray:
    return np.column_stack([tr["goal"], tr["S"][:, : t + 1], tr["a_s"][:, :t]])


@pytest.fixture(scope="module", params=list(CONFIGS))
def case(request):
    maze = Maze.from_config(CONFIGS[request.param])
    return maze, enumerate_pi0(maze, HORIZON)


def test_enumeration_is_a_distribution(case):
    maze, trajs = case
    # Survival mass is the receiver's alone; the "small" receiver can exit at step 2.
    assert trajs[0]["w"].sum() == pytest.approx(1.0)
    assert all(np.all(tr["w"] > 0) for tr in trajs)
    assert trajs[HORIZON]["w"].sum() < 1.0
    assert (trajs[HORIZON]["tok"] != 0).any(), "the test maze should deliver some tokens"


# ---------------------------------------------------------------------------------------- receiver
def test_receiver_belief_matches_brute_force(case):
    maze, trajs = case
    n_s = maze.n_sender_cells
    for t, tr in enumerate(trajs):
        labels = tr["goal"] * n_s + tr["S"][:, t]
        brute, rep = posterior(receiver_keys(tr, t), labels, tr["w"], 2 * n_s)
        alpha = bl.receiver_belief(maze, tr["R"][rep], tr["tok"][rep])[:, t]
        # p(goal, S_t | tau^R_t) = 1/2 alpha_t(S_t): the goal stays uniform and independent.
        np.testing.assert_allclose(
            brute.reshape(-1, 2, n_s), 0.5 * np.stack([alpha, alpha], axis=1), atol=1e-12
        )


def test_receiver_pair_and_action_match_brute_force(case):
    maze, trajs = case
    n_s = maze.n_sender_cells
    for t in range(1, HORIZON + 1):
        tr = trajs[t]
        keys = receiver_keys(tr, t)
        brute, rep = posterior(keys, tr["S"][:, t - 1] * n_s + tr["S"][:, t], tr["w"], n_s * n_s)
        alpha = bl.receiver_belief(maze, tr["R"][rep], tr["tok"][rep])
        pair = bl.sender_pair_posterior(maze, alpha[:, t - 1], tr["R"][rep, t - 1], tr["tok"][rep, t])
        np.testing.assert_allclose(brute, pair.reshape(len(rep), -1), atol=1e-12)
        np.testing.assert_allclose(pair.sum(axis=-2), alpha[:, t], atol=1e-12)

        keys = np.column_stack([keys, tr["S"][:, t - 1], tr["S"][:, t]])
        brute, rep = posterior(keys, tr["a_s"][:, t - 1], tr["w"], N_ACTIONS)
        act = bl.sender_action_posterior(
            maze, tr["S"][rep, t - 1], tr["S"][rep, t], tr["R"][rep, t - 1], tr["tok"][rep, t]
        )
        np.testing.assert_allclose(brute, act, atol=1e-12)


def test_sender_histories_match_brute_force_path_posterior():
    maze = Maze.from_config(SMALL)
    tr = enumerate_pi0(maze, HORIZON)[HORIZON]
    key = row_ids(receiver_keys(tr, HORIZON))
    hist = np.column_stack([tr["S"], tr["a_s"]])
    # The history with a delivered token whose sender paths are the most varied.
    pairs = np.unique(np.column_stack([key, row_ids(hist)]), axis=0)
    keys, n_paths = np.unique(pairs[:, 0], return_counts=True)
    with_token = np.isin(keys, key[(tr["tok"] != 0).any(axis=1)])
    mine = key == keys[np.argmax(np.where(with_token, n_paths, -1))]
    outcomes, o_inv = np.unique(hist[mine], axis=0, return_inverse=True)
    brute = np.bincount(o_inv.ravel(), weights=tr["w"][mine]) / tr["w"][mine].sum()
    assert len(outcomes) > 5

    n = 40_000
    i = np.flatnonzero(mine)[0]
    cells, tokens = np.repeat(tr["R"][i : i + 1], n, 0), np.repeat(tr["tok"][i : i + 1], n, 0)
    alpha = bl.receiver_belief(maze, cells, tokens)
    s, a = bl.sample_sender_histories(maze, alpha, cells, tokens, np.random.default_rng(0))
    assert s.shape == (n, HORIZON + 1, HORIZON + 1) and a.shape == (n, HORIZON + 1, HORIZON)
    assert (s[:, 1, 2:] == -1).all() and (a[:, 1, 1:] == -1).all() and (s[:, 0, 0] == maze.sender_start).all()
    drawn = np.column_stack([s[:, HORIZON], a[:, HORIZON]])
    ids = row_ids(np.concatenate([outcomes, drawn]))
    assert np.isin(ids[len(outcomes) :], ids[: len(outcomes)]).all(), "drew an impossible history"
    freq = (ids[len(outcomes) :, None] == ids[None, : len(outcomes)]).mean(axis=0)
    np.testing.assert_array_less(np.abs(freq - brute), 5 * np.sqrt(brute * (1 - brute) / n) + 1e-3)


def test_design_factored_filter_is_wrong_after_a_token():
    """Update-then-predict with the plain random-walk kernel (the DESIGN's wording read literally)
    gets the evidence on S_k right but misplaces S_{k+1}: the token also reveals the action."""
    maze = Maze.from_config(SMALL)
    tr = enumerate_pi0(maze, 3)[3]
    on = tr["tok"][:, 3] != 0  # a token delivered at the last step: the sender hinted from the booth
    booth = maze.sender_cell(2, 1)
    assert np.all(tr["S"][on, 3] == booth) and np.all(tr["S"][on, 2] == booth)

    hint = maze.p_deliver[:, maze.receiver_booth, :].mean(axis=1)
    kernel = (maze.sender_next[:, :, None] == np.arange(maze.n_sender_cells)).mean(axis=1)
    i = np.flatnonzero(on)[0]
    a = bl.receiver_belief_init(maze)
    for k in range(3):
        lik = hint if tr["tok"][i, k + 1] != 0 else 1 - hint
        lik = lik if tr["R"][i, k] == maze.receiver_booth else np.ones_like(hint)
        smoothed = a * lik / (a * lik).sum()
        a = smoothed @ kernel
    assert smoothed[booth] == pytest.approx(1.0)  # the evidence on S_2 is right ...
    assert a[booth] == pytest.approx(kernel[booth, booth]) and a[booth] < 1  # ... S_3 is not
    assert bl.receiver_belief(maze, tr["R"][i : i + 1], tr["tok"][i : i + 1])[0, 3, booth] == 1.0


# ---------------------------------------------------------------------------------------- sender
def test_sender_belief_matches_brute_force(case):
    maze, trajs = case
    n_r = maze.n_receiver_cells
    beta = bl.sender_belief(maze)
    assert beta.shape == (maze.config.episode_limit + 1, n_r)
    for t, tr in enumerate(trajs):
        brute, _ = posterior(sender_keys(tr, t), tr["R"][:, t], tr["w"], n_r)
        np.testing.assert_allclose(brute, np.broadcast_to(beta[t], brute.shape), atol=1e-12)
        if t == 0:
            continue
        labels = tr["R"][:, t - 1] * n_r + tr["R"][:, t]
        brute, _ = posterior(sender_keys(tr, t), labels, tr["w"], n_r * n_r)
        pair = bl.receiver_pair_posterior(maze, t).ravel()
        np.testing.assert_allclose(brute, np.broadcast_to(pair, brute.shape), atol=1e-12)


def test_sender_hidden_token_matches_brute_force(case):
    """The receiver's current token is hidden from the sender: p(R_t, o_t | tau^S_t) from the pair and
    the real sender action equals brute force (and is not the product of beta_t and any token law)."""
    maze, trajs = case
    n_r = maze.n_receiver_cells
    for t in range(1, HORIZON + 1):
        tr = trajs[t]
        col = bl._TOKEN_COLUMN[tr["tok"][:, t] + 1]
        brute, rep = posterior(sender_keys(tr, t), tr["R"][:, t] * 3 + col, tr["w"], n_r * 3)
        pair = bl.receiver_pair_posterior(maze, np.full(len(rep), t))  # [K, nR, nR]
        p_tok = maze.token_probabilities(tr["S"][rep, t - 1, None], np.arange(n_r)[None])  # [K, nR, 7, 3]
        p_tok = np.take_along_axis(p_tok, tr["a_s"][rep, t - 1, None, None, None], axis=2)[:, :, 0]
        exact = np.einsum("kpr,kpo->kro", pair, p_tok).reshape(len(rep), -1)
        np.testing.assert_allclose(brute, exact, atol=1e-12)


# ---------------------------------------------------------------------------------------- filter mechanics
def random_episodes(maze: Maze, n: int, seed: int):
    """pi_0 rollouts with the core; cells and tokens padded with the last value after the end."""
    rng = np.random.default_rng(seed)
    state = maze.reset_state(rng.integers(2, size=n))
    limit = maze.config.episode_limit
    r, s, tok = (np.zeros((n, limit + 1), np.int64) for _ in range(3))
    r[:, 0], s[:, 0] = state.receiver, state.sender
    lengths = np.full(n, limit)
    done = np.zeros(n, bool)
    for k in range(limit):
        res = maze.step(state, rng.integers(7, size=n), rng.integers(7, size=n), rng.random(n))
        state = res.state
        r[:, k + 1], s[:, k + 1], tok[:, k + 1] = state.receiver, state.sender, state.token
        ended = (res.terminated | res.truncated) & ~done
        lengths[ended] = k + 1
        done |= ended
    return r, s, tok, lengths


@pytest.mark.parametrize("noise", [0.1, 0.5])
def test_filter_on_presets_is_normalised_and_covers_truth(noise):
    for maze in (
        Maze.from_config(PBMazeConfig.mpbmaze(noise=noise)),
        Maze.from_config(PBMazeConfig.spbmaze()),
    ):
        r, s, tok, lengths = random_episodes(maze, 256, seed=1)
        alpha = bl.receiver_belief(maze, r, tok, lengths)
        np.testing.assert_allclose(alpha.sum(-1), 1.0)
        assert np.all(alpha[..., ~maze.sender_floor.ravel()] == 0)
        t = np.arange(r.shape[1])
        valid = t[None] <= lengths[:, None]
        truth = np.take_along_axis(alpha, s[..., None], axis=-1)[..., 0]
        assert np.all(truth[valid] > 0), "the real sender cell must be possible"
        # Rows after the end repeat the last filtered belief.
        last = alpha[np.arange(len(r)), lengths]
        assert np.all(alpha == np.where(valid[..., None], alpha, last[:, None]))
        # The incremental form gives the same filter.
        a = bl.receiver_belief_init(maze, (len(r),))
        for k in range(int(lengths.min())):
            a = bl.receiver_belief_step(maze, a, r[:, k], tok[:, k + 1])
            np.testing.assert_allclose(a, alpha[:, k + 1], atol=1e-12)


def test_sender_histories_are_consistent_on_presets():
    maze = Maze.from_config(PBMazeConfig.mpbmaze(noise=0.3))
    r, _, tok, lengths = random_episodes(maze, 128, seed=2)
    assert lengths.min() < maze.config.episode_limit, "want some early exits"
    alpha = bl.receiver_belief(maze, r, tok, lengths)
    cells, actions = bl.sample_sender_histories(maze, alpha, r, tok, np.random.default_rng(1), lengths)
    t = np.arange(r.shape[1])
    drawn = (t[None, :, None] <= lengths[:, None, None]) & (t[None, None, :] <= t[None, :, None])
    np.testing.assert_array_equal(cells >= 0, drawn)
    np.testing.assert_array_equal(actions >= 0, drawn[..., 1:])
    assert np.all(cells[..., 0][drawn[..., 0]] == maze.sender_start)
    ok = drawn[..., 1:]
    moved = maze.sender_next[np.maximum(cells[..., :-1], 0), np.maximum(actions, 0)]
    np.testing.assert_array_equal(moved[ok], cells[..., 1:][ok])
    sent = np.broadcast_to(tok[:, None, 1:], ok.shape)
    hint = np.where(actions == 5, -1, np.where(actions == 6, 1, 0))
    assert np.all(hint[ok & (sent != 0)] == sent[ok & (sent != 0)]), "a token was sent by its hint"
    last = cells[:, t, t]
    assert np.all(alpha[np.arange(len(r))[:, None], t, last][last >= 0] > 0)


def test_never_delivering_booth_and_impossible_evidence():
    maze = Maze.from_config(ALCOVES)
    dead = maze.sender_cell(1, 2)  # noise 1
    assert maze.booth_id[dead] >= 0
    # Receiver on its booth, token delivered: the sender was on a booth that can deliver.
    alpha = bl.receiver_belief_step(maze, np.full(maze.n_sender_cells, 1.0), maze.receiver_booth, 1)
    assert alpha[dead] == 0 and alpha[maze.sender_cell(1, 0)] > alpha[maze.sender_cell(2, 1)] > 0
    with pytest.raises(ValueError, match="impossible"):  # a token while the receiver was off its booth
        bl.receiver_belief_step(maze, bl.receiver_belief_init(maze), maze.receiver_start, -1)
    with pytest.raises(ValueError, match="tokens"):
        bl.receiver_belief_step(maze, bl.receiver_belief_init(maze), maze.receiver_booth, 2)


def test_decoy_layouts_and_cache():
    config = PBMazeConfig.spbmaze(reinit_decoys=True, decoys=3)
    base = Maze.from_config(config)
    a, b = base.with_decoys(((3, 0), (4, 0), (5, 2))), base.with_decoys(((0, 1), (1, 1), (2, 1)))
    cells = np.full((1, 4), a.receiver_start)
    tokens = np.zeros((1, 4), np.int64)
    # Alcove decoys open walls: the sender can be in them under layout a, not under b.
    assert bl.receiver_belief(maze=a, receiver_cells=cells, tokens=tokens)[0, 1, a.sender_cell(4, 0)] > 0
    assert bl.receiver_belief(maze=b, receiver_cells=cells, tokens=tokens)[0, 1, b.sender_cell(4, 0)] == 0
    assert bl.belief_tables(a) is bl.belief_tables(a) and bl.belief_tables(a) is not bl.belief_tables(b)
    gone = weakref.ref(a)
    del a, b
    gc.collect()
    assert gone() is None  # the cache does not keep per-episode layouts alive


def test_sender_belief_survival():
    maze = Maze.from_config(PBMazeConfig.spbmaze())
    beta = bl.sender_belief(maze)
    np.testing.assert_allclose(beta.sum(-1), 1.0)
    assert np.all(beta[:, maze.is_exit] == 0) and np.all(beta[:, ~maze.receiver_floor.ravel()] == 0)
    assert beta[0, maze.receiver_start] == 1 and bl.sender_belief(maze, 5).shape == (6, maze.n_receiver_cells)
    with pytest.raises(ValueError):
        bl.sender_belief(maze, maze.config.episode_limit + 1)
    with pytest.raises(ValueError):
        bl.receiver_pair_posterior(maze, 0)


# ---------------------------------------------------------------------------------------- sampling
def _check_frequencies(draws: np.ndarray, probs: np.ndarray) -> None:
    n = draws.size
    freq = np.bincount(draws.ravel(), minlength=probs.size) / n
    assert np.all(freq[probs == 0] == 0)
    np.testing.assert_array_less(np.abs(freq - probs), 5 * np.sqrt(probs * (1 - probs) / n) + 1e-9)


def test_sample_categorical_uniforms_and_zero_mass():
    probs = np.array([[0.0, 0.5, 0.0, 0.5], [0.2, 0.0, 0.8, 0.0]])
    u = np.array([[0.0, 0.0], [0.4999, 0.2], [0.5, 0.9999999]])
    idx = bl.sample_categorical(np.broadcast_to(probs, (3, 2, 4)), u)
    np.testing.assert_array_equal(idx, [[1, 0], [1, 2], [3, 2]])
    with pytest.raises(ValueError):
        bl.sample_categorical(probs, np.zeros(3))
    with pytest.raises(ValueError, match="mass"):
        bl.sample_categorical(np.zeros((2, 4)), np.zeros(2))


def test_sampling_frequencies():
    rng = np.random.default_rng(0)
    maze = Maze.from_config(PBMazeConfig.mpbmaze(noise=0.3))
    n = 100_000
    r, _, tok, lengths = random_episodes(maze, 64, seed=3)
    k = int(np.argmax((tok != 0).any(axis=1)))  # an episode with a delivered token
    alpha = bl.receiver_belief(maze, r[k : k + 1], tok[k : k + 1], lengths[k : k + 1])[0]
    t = int(np.flatnonzero(tok[k])[0])
    a_t = np.broadcast_to(alpha[t], (n, maze.n_sender_cells))
    _check_frequencies(bl.sample_sender_cells(a_t, rng), alpha[t])

    prev, cell = bl.sample_sender_cell_pairs(
        maze, np.broadcast_to(alpha[t - 1], a_t.shape), np.full(n, r[k, t - 1]), np.full(n, tok[k, t]), rng
    )
    pair = bl.sender_pair_posterior(maze, alpha[t - 1], r[k, t - 1], tok[k, t])
    _check_frequencies(prev * maze.n_sender_cells + cell, pair.ravel())

    _check_frequencies(bl.sample_receiver_cells(maze, np.full(n, 4), rng), bl.sender_belief(maze)[4])
    prev, cell = bl.sample_receiver_cell_pairs(maze, np.full(n, 4), rng)
    _check_frequencies(prev * maze.n_receiver_cells + cell, bl.receiver_pair_posterior(maze, 4).ravel())

    goals = bl.sample_goals(n, rng)
    assert set(np.unique(goals)) == {0, 1} and abs(goals.mean() - 0.5) < 5 * 0.5 / np.sqrt(n)


def test_fictitious_states():
    rng = np.random.default_rng(0)
    maze = Maze.from_config(PBMazeConfig.spbmaze())
    n = 50_000
    booth, r_booth = maze.sender_cell(7, 1), maze.receiver_booth

    # Receiver learner at t = 0 and at t with a token just delivered from the only booth.
    real = MazeState(
        np.full(n, booth), np.full(n, r_booth), np.zeros(n, np.int64), np.full(n, -1, np.int8), np.full(n, 5)
    )
    real.t[: n // 2] = 0
    real.token[: n // 2] = 0
    real.receiver[: n // 2] = maze.receiver_start
    alpha_prev = np.zeros((n, maze.n_sender_cells))
    alpha_prev[:, booth] = 0.5
    alpha_prev[:, maze.sender_cell(6, 1)] = 0.5
    fict, s_prev, a_prev = bl.fictitious_states_for_receiver(maze, real, alpha_prev, np.full(n, r_booth), rng)
    first = real.t == 0
    assert np.all(fict.sender[first] == maze.sender_start) and np.all(s_prev[first] == -1)
    assert np.all(fict.sender[~first] == booth) and np.all(s_prev[~first] == booth)
    assert set(np.unique(a_prev[~first])) == {5}  # HINT-UP made the -1 token
    for field in ("receiver", "token", "t"):
        np.testing.assert_array_equal(getattr(fict, field), getattr(real, field))
    assert abs(fict.goal.mean() - 0.5) < 0.02
    maze.step(fict, rng.integers(7, size=n), rng.integers(7, size=n), rng.random(n))  # steppable

    # Sender learner after hinting from the booth: a token iff the receiver stood on its booth at t-1.
    t = 6
    real = MazeState(
        np.full(n, booth), np.zeros(n, np.int64), np.ones(n, np.int64), np.zeros(n, np.int8), np.full(n, t)
    )
    fict, r_prev, a_prev = bl.fictitious_states_for_sender(maze, real, np.full(n, booth), np.full(n, 6), rng)
    np.testing.assert_array_equal(fict.token != 0, r_prev == r_booth)
    assert set(np.unique(fict.token)) == {0, 1}
    np.testing.assert_array_equal(maze.receiver_next[r_prev, a_prev], fict.receiver)
    p_booth = bl.receiver_pair_posterior(maze, t)[r_booth].sum()
    assert abs((fict.token != 0).mean() - p_booth) < 5 * np.sqrt(p_booth * (1 - p_booth) / n)
    assert np.all(fict.sender == booth) and np.all(fict.goal == 1) and not maze.is_exit[fict.receiver].any()
