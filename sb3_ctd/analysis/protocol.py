"""Is the talk real? Measures of a trained pair's protocol (Lowe et al., 2019; Hu et al., 2020).

Every function plays greedy episodes of a PBMaze with a *policy*: anything with SB3's recurrent
``predict(obs, state, episode_start, deterministic)`` on the central env (an sb3-ctd model, its
``MlpLstmPolicy``, a :class:`PairedPolicy`, a scripted policy). Each measure uses the same
evaluation seeds, so two measures of one policy differ only by what they change.

- :func:`signalling`: the sender's delivered tokens per goal, their mutual information with the
  goal (bits) and the speaker's consistency;
- :func:`interventions`: the task return with the channel intact, with every heard token replaced
  by a constant, by uniform noise, negated, or delayed by a few live steps
  (:class:`~sb3_ctd.envs.interventions.ChannelIntervention`), and :func:`code_carrier`: whether
  the code is in the token's value, its timing, both or neither;
- :func:`causal_influence`: how much the heard token moves the receiver (its action distribution on
  the step it hears the token, the exit it takes);
- :func:`cross_play`: seed i's sender with seed j's receiver, for every pair of policies.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_ctd.common.evaluation import RecurrentPredictor
from sb3_ctd.envs.interventions import ChannelIntervention
from sb3_ctd.envs.pbmaze import PBMazeEnv
from sb3_ctd.maze.config import PBMazeConfig
from sb3_ctd.maze.core import ACTION_TOKEN, GOAL_NAMES

#: Tokens as the reports name them.
TOKEN_NAMES = {-1: "-1", 1: "+1"}


#: What the measures play: SB3's recurrent ``predict`` on the central env's batched observations.
RecurrentPolicy = RecurrentPredictor


@dataclass
class EpisodeRecord:
    """One greedy episode: its goal, the tokens the sender delivered and the receiver heard, the
    exit taken (None: truncated), the task return, and the receiver's action distribution on the
    first step it heard a token, as played and with that token negated (None without one, or for
    a policy without ``action_probabilities``)."""

    goal: str
    delivered: list[int] = field(default_factory=list)
    heard: list[int] = field(default_factory=list)
    exit: str | None = None
    task_return: float = 0.0
    first_heard_probs: np.ndarray | None = None
    first_heard_negated_probs: np.ndarray | None = None


def play(
    policy: RecurrentPolicy,
    config: PBMazeConfig,
    n_episodes: int = 200,
    seed: int = 0,
    mode: str = "intact",
    token: int | None = None,
) -> list[EpisodeRecord]:
    """``n_episodes`` greedy episodes of ``policy`` on ``config`` under the channel intervention
    ``mode`` (:class:`ChannelIntervention`), played side by side in one batch (one ``predict`` per
    step for all); episode k is reset with seed ``seed + k``."""
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    envs = [ChannelIntervention(PBMazeEnv(config), mode, token) for _ in range(n_episodes)]
    resets = [env.reset(seed=seed + k) for k, env in enumerate(envs)]
    observations = [obs for obs, _ in resets]
    records = [EpisodeRecord(goal=info["goal"]) for _, info in resets]
    probabilities = getattr(policy, "action_probabilities", None)
    running = np.ones(n_episodes, dtype=bool)
    state, start = None, np.ones(n_episodes, dtype=bool)
    while running.any():
        batch = {name: np.stack([obs[name] for obs in observations]) for name in observations[0]}
        heard = batch["receiver"][:, -1].astype(int)
        first = [k for k in np.flatnonzero(running & (heard != 0)) if records[k].first_heard_probs is None]
        if first and probabilities is not None:
            flipped = {**batch, "receiver": batch["receiver"].copy()}
            flipped["receiver"][:, -1] = -heard
            probs = probabilities(batch, state, start)[0]
            negated = probabilities(flipped, state, start)[0]
            for k in first:
                records[k].first_heard_probs = probs[k, 1]
                records[k].first_heard_negated_probs = negated[k, 1]
        actions, state = policy.predict(batch, state=state, episode_start=start, deterministic=True)
        actions = np.asarray(actions)
        start = np.zeros(n_episodes, dtype=bool)
        for k in np.flatnonzero(running):
            obs, reward, terminated, truncated, info = envs[k].step(actions[k])
            observations[k] = obs
            record = records[k]
            record.task_return += float(reward)
            if info["message_delivered"]:
                record.delivered.append(int(ACTION_TOKEN[int(actions[k, 0])]))
            if info["heard_token"]:
                record.heard.append(int(info["heard_token"]))
            if terminated:
                record.exit = GOAL_NAMES[0] if info["receiver_pos"][1] == 0 else GOAL_NAMES[1]
            running[k] = not (terminated or truncated)
    return records


def mean_return(records: Sequence[EpisodeRecord]) -> float:
    """The mean task return of the episodes."""
    return float(np.mean([r.task_return for r in records]))


def _tokens_per_goal(records: Sequence[EpisodeRecord]) -> dict[str, Counter[int]]:
    """Per goal, how often the sender delivered each token."""
    return {goal: Counter(t for r in records if r.goal == goal for t in r.delivered) for goal in GOAL_NAMES}


def token_distribution(records: Sequence[EpisodeRecord]) -> dict[str, dict[str, float]]:
    """Per goal, the fraction of its delivered tokens that were -1 and +1 (empty: none delivered)."""
    out: dict[str, dict[str, float]] = {}
    for goal, counts in _tokens_per_goal(records).items():
        total = sum(counts.values())
        out[goal] = {name: counts[t] / total for t, name in TOKEN_NAMES.items()} if total else {}
    return out


def goal_token_mi(records: Sequence[EpisodeRecord]) -> float:
    """The mutual information (bits) between the goal and the delivered token, over deliveries."""
    joint = Counter((r.goal, t) for r in records for t in r.delivered)
    total = sum(joint.values())
    if total == 0:
        return 0.0
    goals = Counter({g: sum(n for (gg, _), n in joint.items() if gg == g) for g in GOAL_NAMES})
    tokens = Counter({t: sum(n for (_, tt), n in joint.items() if tt == t) for t in TOKEN_NAMES})
    return sum(n / total * math.log2(n * total / (goals[g] * tokens[t])) for (g, t), n in joint.items() if n)


def speaker_consistency(records: Sequence[EpisodeRecord]) -> float | None:
    """Of all delivered tokens, the fraction that are their goal's most frequent token: 1 for a
    sender that says one token per goal, 0.5 for one whose token is a coin flip (None: nothing
    delivered). A sender that says the same token for both goals is consistent but carries no
    information (see :func:`goal_token_mi`)."""
    per_goal = _tokens_per_goal(records).values()
    total = sum(sum(counts.values()) for counts in per_goal)
    return sum(max(counts.values(), default=0) for counts in per_goal) / total if total else None


def convention(records: Sequence[EpisodeRecord]) -> dict[str, int | None]:
    """The sender's code: per goal, its most frequent delivered token (None: none delivered)."""
    return {
        goal: counts.most_common(1)[0][0] if counts else None
        for goal, counts in _tokens_per_goal(records).items()
    }


#: The channel interventions of :func:`interventions`: name -> (``ChannelIntervention`` mode, token).
INTERVENTION_PLAYS = {
    "intact": ("intact", None),
    **{f"constant_{name}": ("constant", token) for token, name in TOKEN_NAMES.items()},
    "noise": ("noise", None),
    "negated": ("negated", None),
    "delayed": ("delayed", None),
}
#: How far below ``intact`` an intervention's return must fall to count as breaking the code.
CODE_DROP = 0.2
#: The answers of :func:`code_carrier`.
CODE_CARRIERS = ("token", "timing", "both", "none")


def play_interventions(
    policy: RecurrentPolicy, config: PBMazeConfig, n_episodes: int = 200, seed: int = 0
) -> dict[str, list[EpisodeRecord]]:
    """The episodes of every intervention of :data:`INTERVENTION_PLAYS`, on the same seeds: what
    :func:`interventions`, :func:`signalling` and :func:`causal_influence` are computed from."""
    return {
        name: play(policy, config, n_episodes, seed, mode, token)
        for name, (mode, token) in INTERVENTION_PLAYS.items()
    }


def signalling_of(records: Sequence[EpisodeRecord]) -> dict[str, Any]:
    """:func:`signalling` of episodes played with the channel intact."""
    return {
        "token_distribution": token_distribution(records),
        "mi_bits": goal_token_mi(records),
        "consistency": speaker_consistency(records),
        "convention": convention(records),
        "delivery_fraction": float(np.mean([bool(r.delivered) for r in records])),
    }


def interventions_of(plays: dict[str, list[EpisodeRecord]]) -> dict[str, float]:
    """:func:`interventions` of the episodes of :func:`play_interventions`."""
    out = {name: mean_return(records) for name, records in plays.items()}
    out["constant"] = float(np.mean([out[f"constant_{name}"] for name in TOKEN_NAMES.values()]))
    return out


def code_carrier(interventions: dict[str, float], drop: float = CODE_DROP) -> str:
    """What carries the code, from the greedy returns ``intact``, ``constant`` and ``delayed`` of
    :func:`interventions`: a constant token keeps the timing of the live steps and removes the
    value, a delay keeps the values and moves their timing, so a return at least ``drop`` below
    ``intact`` under one of them only says that the receiver reads what it removes: ``"token"``
    (constant drops, delayed does not), ``"timing"`` (delayed drops, constant does not),
    ``"both"``, or ``"none"`` (neither: the receiver does not depend on the channel in a way
    these detect). Returns are compared to 1e-9, so a drop of exactly ``drop`` counts."""
    if drop <= 0:
        raise ValueError(f"drop must be > 0, got {drop}")
    intact = interventions["intact"]
    token, timing = (intact - interventions[k] >= drop - 1e-9 for k in ("constant", "delayed"))
    if token and timing:
        return "both"
    return "token" if token else "timing" if timing else "none"


def causal_influence_of(
    intact: Sequence[EpisodeRecord], negated: Sequence[EpisodeRecord]
) -> dict[str, float | None]:
    """:func:`causal_influence` of the same episodes played intact and negated."""
    heard = [k for k, r in enumerate(intact) if r.heard]
    out: dict[str, float | None] = {
        "exit_change": float(np.mean([intact[k].exit != negated[k].exit for k in heard])) if heard else None,
        "kl_bits": None,
        "action_change": None,
    }
    pairs = [
        (r.first_heard_probs, r.first_heard_negated_probs)
        for r in intact
        if r.first_heard_probs is not None and r.first_heard_negated_probs is not None
    ]
    if pairs:
        p, q = (np.clip(np.stack(x), 1e-12, None) for x in zip(*pairs))
        out["kl_bits"] = float(np.mean(np.sum(p * np.log2(p / q), axis=-1)))
        out["action_change"] = float(np.mean(p.argmax(-1) != q.argmax(-1)))
    return out


def signalling(
    policy: RecurrentPolicy, config: PBMazeConfig, n_episodes: int = 200, seed: int = 0
) -> dict[str, Any]:
    """The sender's side of the protocol: ``token_distribution`` per goal, ``mi_bits`` (goal vs
    token), ``consistency`` (:func:`speaker_consistency`), ``convention`` (goal -> token) and
    ``delivery_fraction`` (episodes with a delivered token)."""
    return signalling_of(play(policy, config, n_episodes, seed))


def interventions(
    policy: RecurrentPolicy, config: PBMazeConfig, n_episodes: int = 200, seed: int = 0
) -> dict[str, float]:
    """Greedy task returns with the channel ``intact``, ``constant`` (the mean over the constant
    tokens -1 and +1, each also under ``constant_-1`` / ``constant_+1``), ``noise``,
    ``negated`` and ``delayed`` (by 1 to 3 live steps), on the same episodes' seeds."""
    return interventions_of(play_interventions(policy, config, n_episodes, seed))


def causal_influence(
    policy: RecurrentPolicy, config: PBMazeConfig, n_episodes: int = 200, seed: int = 0
) -> dict[str, float | None]:
    """How much the heard token moves the receiver, over the episodes in which it hears one:

    - ``exit_change``: the fraction whose exit differs when every heard token is negated (same
      seeds; both runs identical up to the first heard token);
    - ``kl_bits``: the mean KL divergence (bits) of the receiver's action distribution on the step
      it first hears a token, from the one it would have with that token negated, at the same
      recurrent state (None for a policy without ``action_probabilities``);
    - ``action_change``: the fraction of those steps whose most likely action differs.
    """
    return causal_influence_of(
        play(policy, config, n_episodes, seed), play(policy, config, n_episodes, seed, "negated")
    )


class PairedPolicy:
    """One policy's sender with another's receiver, each with its own recurrent state (cross-play).

    :param sender: the policy whose sender acts (its receiver's actions are dropped).
    :param receiver: the policy whose receiver acts.
    """

    def __init__(self, sender: RecurrentPolicy, receiver: RecurrentPolicy):
        self.sender, self.receiver = sender, receiver

    def predict(
        self,
        observation: dict[str, np.ndarray],
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, Any]:
        """Joint actions: the sender's of one policy, the receiver's of the other."""
        sender_state, receiver_state = (None, None) if state is None else state
        a, sender_state = self.sender.predict(observation, sender_state, episode_start, deterministic)
        b, receiver_state = self.receiver.predict(observation, receiver_state, episode_start, deterministic)
        actions = np.array(a, copy=True)
        actions[..., 1] = np.asarray(b)[..., 1]
        return actions, (sender_state, receiver_state)


def cross_play(
    policies: Sequence[RecurrentPolicy], config: PBMazeConfig, n_episodes: int = 200, seed: int = 0
) -> dict[str, Any]:
    """``returns[i][j]``: the greedy task return of policy i's sender with policy j's receiver (the
    diagonal is self-play); ``conventions``: each sender's goal -> token code; ``shared_convention``:
    the fraction of pairs i != j whose senders use the same code (None for fewer than 2 policies)."""
    returns = [
        [mean_return(play(PairedPolicy(s, r), config, n_episodes, seed)) for r in policies] for s in policies
    ]
    codes = [convention(play(p, config, n_episodes, seed)) for p in policies]
    n = len(policies)
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    shared = float(np.mean([codes[i] == codes[j] for i, j in pairs])) if pairs else None
    return {"returns": returns, "conventions": codes, "shared_convention": shared}
