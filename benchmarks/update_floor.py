"""The cost of one learner update against a bare-PyTorch compute floor, and the levers tried on it.

    python benchmarks/update_floor.py [--rounds 15] [--levers]

The **floor** is what one update of both agents cannot go below in eager PyTorch on the CPU: the
same two LSTMs (obs 74 and 46 -> 128) and heads (two 128-unit layers, dueling value/advantage, a
message unit) run forward and backward over one padded batch of 32 episodes x 21 observations
(20 steps and the final one), a TD-style squared error, ``zero_grad`` and a fused Adam step. No
replay, no targets, no clipping, no learner around it.

The learner's update is ``model.train(1, 32)`` of a model whose replay was filled by 3 000 env
steps of ``learn``. The two are timed alternately in the same process (``--rounds`` rounds of 10
calls each), so that the machine's load (other jobs share its 2 cores) weighs on both alike; the
medians and the median of the per-round ratios are reported. One torch thread.

``--levers`` also times the LSTM alternatives that were measured for skipping padded steps (one
padded call, ``pack_padded_sequence``, the padded batch cut into time chunks that drop the
finished episodes, a Python-loop LSTM with a hand-written backward) and the heads on every row
against the heads on each episode's own rows, on a batch with the replay's episode lengths, and
both agents' LSTMs in one call against two, and
the floor and IQL's update under bfloat16 autocast (oneDNN's AMX / AVX-512 BF16 kernels where the
CPU has them; not the package's way: the update stays in float32).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch as th
from torch import nn

OBS_DIMS = (74, 46)  # sender, receiver
N_ACTIONS = 7
HIDDEN = 128
BATCH, STEPS = 32, 20


class BareCNet(nn.Module):
    """The C-Net's layers as plain modules (no package code): LSTM, trunk, dueling heads, message."""

    def __init__(self, obs_dim: int):
        super().__init__()
        self.lstm = nn.LSTM(obs_dim, HIDDEN)
        self.trunk = nn.Sequential(nn.Linear(HIDDEN, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, HIDDEN), nn.ReLU())
        self.value, self.advantage, self.message = (nn.Linear(HIDDEN, n) for n in (1, N_ACTIONS, 1))

    def forward(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        features, _ = self.lstm(obs)
        hidden = self.trunk(features)
        advantage = self.advantage(hidden)
        q_values = self.value(hidden) + advantage - advantage.mean(-1, keepdim=True)
        return q_values, self.message(hidden).squeeze(-1)


def floor_update(seed: int = 0) -> Callable[[], None]:
    """One call = forward + backward of both agents' networks on one batch, plus a fused Adam step."""
    th.manual_seed(seed)
    nets = [BareCNet(d) for d in OBS_DIMS]
    optimizer = th.optim.Adam([p for net in nets for p in net.parameters()], lr=1e-4, fused=True)
    observations = [th.rand(STEPS + 1, BATCH, d) for d in OBS_DIMS]
    actions = th.randint(0, N_ACTIONS, (STEPS, BATCH, 1))
    targets = th.rand(STEPS, BATCH)

    def update() -> None:
        loss = th.zeros(())
        for net, obs in zip(nets, observations, strict=True):
            q_values, message = net(obs)
            q_taken = q_values[:-1].gather(-1, actions).squeeze(-1)
            loss = loss + 0.5 * ((q_taken - targets) ** 2).mean() + 0.0 * message.sum()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return update


def trained_model(name: str, steps: int = 3000):
    """IQL or CTDL with its defaults on SPBMaze (8 envs, seed 0), its replay filled by ``steps``."""
    from sb3_ctd import CTDL, IQL
    from sb3_ctd.registry import make_env

    cls = {"IQL": IQL, "CTDL": CTDL}[name]
    model = cls("MlpLstmPolicy", make_env("SPBMaze-v0", 8, seed=0), seed=0)
    model.learn(steps)
    return model


def per_call_ms(run: Callable[[], None], calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        run()
    return (time.perf_counter() - start) / calls * 1e3


def interleaved(runs: dict[str, Callable[[], None]], rounds: int, calls: int = 10) -> dict[str, list[float]]:
    """ms per call of each run, ``rounds`` times, the runs alternating within each round."""
    for run in runs.values():
        run()  # warm-up: allocations, oneDNN primitives
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(rounds):
        for name, run in runs.items():
            times[name].append(per_call_ms(run, calls))
    return times


def update_against_floor(model, rounds: int = 15) -> dict[str, float]:
    """Median ms of the learner's update and of the floor, timed alternately, and their ratio."""
    floor = floor_update()
    times = interleaved({"update": lambda: model.train(1, model.batch_size), "floor": floor}, rounds)
    ratios = [u / f for u, f in zip(times["update"], times["floor"], strict=True)]
    return {
        "update_ms": statistics.median(times["update"]),
        "floor_ms": statistics.median(times["floor"]),
        "ratio": statistics.median(ratios),
    }


# ---------------------------------------------------------------------------------------- levers
class LoopLSTM(th.autograd.Function):
    """An LSTM unrolled in Python from a zero state, with a hand-written backward (no autograd
    graph per step). A lever measured against oneDNN's LSTM, not used by the package."""

    @staticmethod
    def forward(ctx, x, w_ih, w_hh, b_ih, b_hh):
        steps, batch, _ = x.shape
        h = w_hh.shape[1]
        gates = th.addmm(b_ih + b_hh, x.reshape(steps * batch, -1), w_ih.t()).view(steps, batch, 4 * h)
        hs, cs, tanh_c = (
            x.new_zeros(steps + 1, batch, h),
            x.new_zeros(steps + 1, batch, h),
            x.new_empty(steps, batch, h),
        )
        for t in range(steps):
            g = gates[t]
            g.addmm_(hs[t], w_hh.t())
            g[:, : 2 * h].sigmoid_()
            g[:, 2 * h : 3 * h].tanh_()
            g[:, 3 * h :].sigmoid_()
            th.mul(g[:, h : 2 * h], cs[t], out=cs[t + 1])
            cs[t + 1].addcmul_(g[:, :h], g[:, 2 * h : 3 * h])
            th.tanh(cs[t + 1], out=tanh_c[t])
            th.mul(g[:, 3 * h :], tanh_c[t], out=hs[t + 1])
        ctx.save_for_backward(x, w_hh, gates, hs, cs, tanh_c)
        return hs[1:]

    @staticmethod
    def backward(ctx, d_out):
        x, w_hh, gates, hs, cs, tanh_c = ctx.saved_tensors
        steps, batch, _ = x.shape
        h = w_hh.shape[1]
        i, f, g, o = gates.split(h, dim=-1)
        factors = th.cat([g * i * (1 - i), cs[:-1] * f * (1 - f), i * (1 - g * g), tanh_c * o * (1 - o)], -1)
        o_dtanh = o * (1 - tanh_c * tanh_c)
        d_gates = th.empty_like(gates)
        d4, f4 = d_gates.view(steps, batch, 4, h), factors.view(steps, batch, 4, h)
        dh, dc = x.new_zeros(batch, h), x.new_zeros(batch, h)
        for t in range(steps - 1, -1, -1):
            dh = dh + d_out[t]
            dc.addcmul_(dh, o_dtanh[t])
            th.mul(dc.unsqueeze(1), f4[t, :, :3], out=d4[t, :, :3])
            th.mul(dh, f4[t, :, 3], out=d4[t, :, 3])
            dc = dc * f[t]
            dh = d_gates[t] @ w_hh
        flat = d_gates.view(steps * batch, 4 * h)
        d_b = flat.sum(0)
        return (
            None,
            flat.t() @ x.reshape(steps * batch, -1),
            flat.t() @ hs[:-1].reshape(steps * batch, h),
            d_b,
            d_b,
        )


def replay_lengths(model, n: int = BATCH, seed: int = 0) -> np.ndarray:
    """The lengths of ``n`` episodes drawn from the model's replay."""
    stored = model.replay_buffer.lengths[: len(model.replay_buffer)]
    return np.random.default_rng(seed).choice(stored, size=n)


def lever_runs(lengths: np.ndarray) -> dict[str, Callable[[], None]]:
    """Forward + backward of the sender's LSTM (and of its heads) on a batch of these lengths."""
    th.manual_seed(0)
    net = BareCNet(OBS_DIMS[0])
    lstm = net.lstm
    observed = th.as_tensor(lengths + 1)  # observations per episode (its steps and the final one)
    horizon = int(observed.max())
    x = th.rand(horizon, len(lengths), OBS_DIMS[0])
    order = th.argsort(observed, descending=True)
    ends = sorted({int(v) for v in observed[order][[0, len(lengths) // 4, len(lengths) // 2, -1]]})
    rows = (th.arange(horizon)[:, None] < observed[None, :]).reshape(-1).nonzero().squeeze(-1)

    def padded():
        out, _ = lstm(x)
        out.sum().backward()

    def packed():
        pack = nn.utils.rnn.pack_padded_sequence(x, observed, enforce_sorted=False)
        out, _ = lstm(pack)
        out.data.sum().backward()

    def chunked():  # episodes sorted by length; each chunk drops those already finished
        xs, state, start, total = x[:, order], None, 0, 0.0
        for end in ends:
            alive = int((observed > start).sum())
            if state is not None:
                state = (state[0][:, :alive], state[1][:, :alive])
            out, state = lstm(xs[start:end, :alive], state)
            total, start = total + out.sum(), end
        total.backward()

    def loop():
        LoopLSTM.apply(
            x, lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0
        ).sum().backward()

    features = th.rand(horizon * len(lengths), HIDDEN, requires_grad=True)

    def heads(selected: th.Tensor | None) -> Callable[[], None]:
        def run():
            hidden = net.trunk(features if selected is None else features.index_select(0, selected))
            (net.advantage(hidden).sum() + net.value(hidden).sum() + net.message(hidden).sum()).backward()

        return run

    return {
        "LSTM, one padded call (the package)": padded,
        "LSTM, pack_padded_sequence": packed,
        f"LSTM, {len(ends)} time chunks": chunked,
        "LSTM, Python loop + own backward": loop,
        "heads, every padded row": heads(None),
        "heads, the episodes' rows (the package)": heads(rows),
    }


def batched_agents_runs() -> dict[str, Callable[[], None]]:
    """Both agents' LSTMs forward and backward on the padded batch: two calls (the package), one
    block-diagonal LSTM over both observations (hidden 256, the same maths with the off-diagonal
    blocks held at 0), and one LSTM over both agents' episodes stacked as a batch of 64 (which
    would share the weights between the roles, as the paper does not: a bound on what one call
    could save)."""
    th.manual_seed(0)
    sender, receiver = (nn.LSTM(d, HIDDEN) for d in OBS_DIMS)
    block = nn.LSTM(sum(OBS_DIMS), 2 * HIDDEN)
    shared = nn.LSTM(max(OBS_DIMS), HIDDEN)
    x_s, x_r = (th.rand(STEPS + 1, BATCH, d) for d in OBS_DIMS)
    both = th.cat([x_s, x_r], dim=-1)
    stacked = th.cat([x_s, nn.functional.pad(x_r, (0, OBS_DIMS[0] - OBS_DIMS[1]))], dim=1)

    def two_calls():
        (sender(x_s)[0].sum() + receiver(x_r)[0].sum()).backward()

    return {
        "both LSTMs, two calls (the package)": two_calls,
        "both LSTMs, one block-diagonal call": lambda: block(both)[0].sum().backward(),
        "both LSTMs, one call, batch 64 (shared)": lambda: shared(stacked)[0].sum().backward(),
    }


def bf16(run: Callable[[], None]) -> Callable[[], None]:
    """``run`` under CPU autocast to bfloat16 (matrix products and the LSTM in bf16, Adam in fp32)."""

    def run_bf16() -> None:
        with th.autocast("cpu", dtype=th.bfloat16):
            run()

    return run_bf16


def bf16_lstm_supported() -> bool:
    """Whether this CPU runs an LSTM under bfloat16 autocast: oneDNN needs AVX-512 BF16 or AMX
    for it and raises ``could not create a primitive descriptor`` on CPUs without them."""
    lstm = th.nn.LSTM(4, 4)
    try:
        with th.autocast("cpu", dtype=th.bfloat16):
            lstm(th.zeros(2, 1, 4))[0].sum().backward()
    except RuntimeError:
        return False
    return True


def bf16_runs(model) -> dict[str, Callable[[], None]]:
    """The floor and the learner's update, each in float32 and under bfloat16 autocast."""
    floor, update = floor_update(), lambda: model.train(1, model.batch_size)
    return {
        "floor": floor,
        "floor, bf16 autocast": bf16(floor),
        "update": update,
        "update, bf16 autocast": bf16(update),
    }


def print_relative(times: dict[str, list[float]], reference: Callable[[str], str]) -> None:
    """Each run's median ms and its ratio to the median of the run ``reference(name)`` names."""
    for name, values in times.items():
        median = statistics.median(values)
        print(f"  {name:<42} {median:7.2f} ms  {median / statistics.median(times[reference(name)]):5.2f}x")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=15, help="alternating rounds of 10 calls each")
    parser.add_argument("--levers", action="store_true", help="also time the LSTM and heads levers")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    print(f"# load average (1 min) {os.getloadavg()[0]:.2f} at start; 1 torch thread")
    print(f"| {'learner':<8} | {'update ms':>9} | {'floor ms':>8} | {'update / floor':>14} |")
    print(f"|{'-' * 10}|{'-' * 11}|{'-' * 10}|{'-' * 16}|")
    models = {}
    for name in ("IQL", "CTDL"):
        models[name] = model = trained_model(name)
        r = update_against_floor(model, args.rounds)
        print(
            f"| {name:<8} | {r['update_ms']:>9.1f} | {r['floor_ms']:>8.1f} | {r['ratio']:>13.2f}x |",
            flush=True,
        )
    if args.levers:
        lengths = replay_lengths(models["IQL"])
        print(
            f"\n# levers on 32 IQL replay episodes: {lengths.sum() + 32} of "
            f"{32 * (lengths.max() + 1)} padded rows real"
        )
        times = interleaved(lever_runs(lengths), args.rounds)
        print_relative(
            times,
            lambda name: (
                "LSTM, one padded call (the package)"
                if name.startswith("LSTM")
                else "heads, every padded row"
            ),
        )
        print("\n# both agents' LSTMs in one call")
        print_relative(
            interleaved(batched_agents_runs(), args.rounds), lambda _: "both LSTMs, two calls (the package)"
        )
        print("\n# IQL's update and the floor under bfloat16 autocast")
        if bf16_lstm_supported():
            times = interleaved(bf16_runs(models["IQL"]), args.rounds)
            print_relative(times, lambda name: name.split(",")[0])
        else:
            print("  unsupported on this CPU (no AVX-512 BF16 or AMX for oneDNN's bfloat16 LSTM)")
    print(f"# load average (1 min) {os.getloadavg()[0]:.2f} at the end")


if __name__ == "__main__":
    main()
