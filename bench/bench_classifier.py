"""Classifier benchmark: training throughput and live per-sample latency, each vs a baseline.

Training (labeled samples per second = scored samples per wall second of forward + backward
+ Adam step, batch of 8 full trials of 2721 samples, the 100/75/50 model):

- ours: the staggered-window scheme (55 windows of 100 per trial, batched), float32;
- baseline: the naive scheme, every trial one 2721-step sequence with every sample scored
  (full-length backpropagation through time; same model, same batch);
- ours + bf16: the same with ``torch.autocast("cpu", torch.bfloat16)``;
- ours, 1 thread: thread scaling (all runs but this use all cores).

Live latency (per sample, one trial, ``LiveClassifier.push``): ours re-runs the model over
the last 100 samples (what the node does); the baseline re-runs the whole history from the
start of the run at each sample (what a naive node that keeps no window would do).

Usage: ``.venv/bin/python bench/bench_classifier.py [--quick] [--threads N]``
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch
import torch.nn.functional as F

from propanom_classify.model import Classifier, LSTMNet, channel_stats
from propanom_classify.synthetic import synthetic_trial
from propanom_classify.train import scored_loss
from propanom_classify.windows import WindowScheme
from propanom_sim.catalog import N_CLASSES, N_SAMPLES


def _batch(n: int) -> tuple[torch.Tensor, torch.Tensor]:
    trials = [synthetic_trial(c % N_CLASSES, c, N_SAMPLES) for c in range(n)]
    x = torch.from_numpy(np.stack([t.sensors for t in trials]).astype(np.float32))
    y = torch.from_numpy(np.stack([t.labels for t in trials]).astype(np.int64))
    return x, y


def _net(x: torch.Tensor) -> LSTMNet:
    torch.manual_seed(0)
    net = LSTMNet()
    net.set_normalization(*channel_stats(x.numpy(), np.arange(len(x))))
    return net


def _step(state: dict, x: torch.Tensor, y: torch.Tensor, mode: str) -> int:
    net, opt = state["net"], state["opt"]
    if mode == "naive":
        logits = net(x)
        loss = F.cross_entropy(logits.reshape(-1, N_CLASSES), y.reshape(-1))
        n = y.numel()
    else:
        loss, n = scored_loss(net, x, y, WindowScheme(), bf16=mode == "bf16")
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return n


def train_rates(
    x: torch.Tensor, y: torch.Tensor, configs: list[tuple[str, str, int]], rounds: int
) -> dict[str, float]:
    """Median labeled samples/s per config; configs run interleaved, one step each per round,
    so a change in background load hits all of them alike. Round 0 is warm-up."""
    states = {}
    for name, _mode, _threads in configs:
        net = _net(x)
        states[name] = {"net": net, "opt": torch.optim.Adam(net.parameters(), lr=3e-4), "t": []}
    for r in range(rounds + 1):
        for name, mode, threads in configs:
            torch.set_num_threads(threads)
            t0 = time.perf_counter()
            n = _step(states[name], x, y, mode)
            if r:
                states[name]["t"].append(n / (time.perf_counter() - t0))
    return {name: float(np.median(states[name]["t"])) for name, _, _ in configs}


def live_latency(x: np.ndarray, mode: str, n: int) -> np.ndarray:
    """Per-sample latencies [s] of ``n`` samples spread over the run."""
    clf = Classifier(_net(torch.from_numpy(x[None])), WindowScheme())
    steps = np.unique(np.linspace(0, len(x) - 1, n).astype(int))
    out = []
    if mode == "stream":
        stream = clf.window_stream(len(x))
        want = set(steps.tolist())
        for t in range(len(x)):
            t0 = time.perf_counter()
            stream.push(x[t], t)
            if t in want:
                out.append(time.perf_counter() - t0)
    elif mode == "window":
        live = clf.live()
        want = set(steps.tolist())
        for t in range(len(x)):
            t0 = time.perf_counter()
            live.push(x[t])
            if t in want:
                out.append(time.perf_counter() - t0)
    else:
        with torch.inference_mode():
            xt = torch.from_numpy(x)
            for t in steps:
                t0 = time.perf_counter()
                torch.softmax(clf.net(xt[None, : t + 1])[0, -1], -1).numpy()
                out.append(time.perf_counter() - t0)
    return np.asarray(out)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer steps (about a minute)")
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--batch", type=int, default=8, help="trials per training step")
    a = p.parse_args()
    steps = 4 if a.quick else 12
    n_lat = 60 if a.quick else 300
    x, y = _batch(a.batch)
    torch.set_num_threads(a.threads)
    print(f"torch {torch.__version__}, {a.threads} threads, batch {a.batch} trials x {N_SAMPLES}")
    print(f"\ntraining throughput (labeled samples/s, median of {steps} interleaved steps)")
    n = a.threads
    configs = [
        ("ours: windows, bf16 autocast", "bf16", n),
        ("baseline: windows, fp32", "window", n),
        ("full-length BPTT, fp32 (not the paper's scheme)", "naive", n),
        ("ours: windows, bf16 autocast, 1 thread", "bf16", 1),
        ("windows, fp32, 1 thread", "window", 1),
    ]
    rates = train_rates(x, y, configs, steps)
    for name, _, _ in configs:
        print(f"  {name:50s} {rates[name]:10.0f}")
    r = {mode + str(t): rates[name] for name, mode, t in configs}
    print(
        f"  bf16 vs fp32: {r[f'bf16{n}'] / r[f'window{n}']:.2f}x ({n} threads), "
        f"{r['bf161'] / r['window1']:.2f}x (1 thread); windows cost "
        f"{r[f'naive{n}'] / r[f'window{n}']:.2f}x full-length BPTT per labeled sample (fp32)"
    )

    torch.set_num_threads(1)  # the node runs one sample at a time; one thread is its setting
    print("\nlive per-sample latency (ms, 1 thread, samples spread over a 2721-sample run)")
    xs = x[0].numpy()
    for name, mode in (
        ("ours: window stream (node default)", "stream"),
        ("last 100 samples (LiveClassifier)", "window"),
        ("baseline: full history from sample 0", "full"),
    ):
        lat = live_latency(xs, mode, n_lat) * 1e3
        print(
            f"  {name:42s} p50 {np.percentile(lat, 50):7.2f}  p99 {np.percentile(lat, 99):7.2f}"
            f"  max {lat.max():7.2f}"
        )


if __name__ == "__main__":
    main()
