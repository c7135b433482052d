"""Classifier benchmark: training throughput and live per-sample latency, each vs a baseline.

Training (labeled samples per second = scored samples per wall second of forward + backward
+ Adam step, batch of 8 full trials of 2721 samples, the 100/75/50 model):

- ours: the staggered-window scheme (55 windows of 100 per trial, batched) with
  ``torch.autocast("cpu", torch.bfloat16)`` (the default on a CPU with native bf16);
- baseline: the same windows in float32, on all cores and on 1 thread;
- for scale only: float32 windows against the naive scheme, every trial one 2721-step
  sequence with every sample scored (full-length backpropagation through time; same model,
  same batch). It is not the paper's scheme and computes each sample once, not twice.
The configurations run interleaved, one step each per round, so load changes hit all alike.

Live latency (per sample, one trial, 1 thread): ours is the node's window stream (one LSTM
step per window) and the last-100-samples context (``LiveClassifier``); the baseline re-runs
the whole history from the start of the run at each sample (what a naive node that keeps no
window would do).

Targets: bf16 faster than fp32 (it is the default where the CPU has native bf16); live p99
well inside the 460 ms sample period.

Usage: ``.venv/bin/python bench/bench_classifier.py [--quick] [--json PATH] [--threads N]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from _table import Row, add_arguments, emit, row
from propanom_classify.model import Classifier, LSTMNet, channel_stats
from propanom_classify.training.train import bf16_supported, scored_loss
from propanom_classify.windows import WindowScheme
from propanom_sim.catalog import N_CLASSES, N_SAMPLES, SAMPLE_PERIOD

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # test support
from synthetic import synthetic_trial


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


def rows(quick: bool = True, threads: int | None = None, batch: int = 8) -> list[Row]:
    """Training throughput (bf16 vs fp32, windows vs full-length BPTT) and live latency."""
    n = threads or os.cpu_count() or 1
    steps = 6 if quick else 12
    n_lat = 60 if quick else 300
    x, y = _batch(batch)
    native_bf16 = bf16_supported("cpu")
    configs = [
        ("bf16", "bf16", n),
        ("fp32", "window", n),
        ("bptt", "naive", n),
        ("bf16-1", "bf16", 1),
        ("fp32-1", "window", 1),
    ]
    if not native_bf16:  # oneDNN cannot build a bf16 LSTM here (train.bf16_supported)
        configs = [c for c in configs if c[1] != "bf16"]
    r = train_rates(x, y, configs, steps)
    torch.set_num_threads(1)  # the node runs one sample at a time; one thread is its setting
    xs = x[0].numpy()
    lat = {mode: live_latency(xs, mode, n_lat) * 1e3 for mode in ("stream", "window", "full")}
    p50 = {k: float(np.percentile(v, 50)) for k, v in lat.items()}
    p99 = {k: float(np.percentile(v, 99)) for k, v in lat.items()}
    period_ms = SAMPLE_PERIOD * 1e3
    setup = f"batch {batch}, median of {steps} steps"

    def train(key: str, base: str, threads: int, what: str, target: str) -> Row:
        if key not in r:
            return row(
                f"classifier: training {what}, {threads} thread{'s' * (threads > 1)}",
                "skipped: no native bf16 on this CPU (fp32 is the default here)",
                "—",
                None,
            )
        met = r[key] > r[base] if target.startswith(">") else None
        return row(
            f"classifier: training {what}, {threads} thread{'s' * (threads > 1)} ({setup})",
            f"{r[key]:.0f} labeled samples/s",
            f"{r[base]:.0f} labeled samples/s",
            r[key] / r[base],
            target,
            met,
        )

    def live(mode: str, name: str) -> Row:
        return row(
            f"classifier: live latency, {name} ({len(lat[mode])} samples, 1 thread)",
            f"p50 {p50[mode]:.2f} ms, p99 {p99[mode]:.2f} ms",
            f"p50 {p50['full']:.2f} ms, p99 {p99['full']:.2f} ms (full history each sample)",
            p99["full"] / p99[mode],
            f"p99 < {period_ms:.0f} ms (one sample period)",
            p99[mode] < period_ms,
        )

    bf16 = "> 1x (bf16 is the default)"
    return [
        train("bf16", "fp32", n, "bf16 vs fp32", bf16),
        train("bf16-1", "fp32-1", 1, "bf16 vs fp32", bf16),
        train("fp32", "bptt", n, "windows vs full BPTT, fp32", "— (for scale only)"),
        live("stream", "window stream (node default)"),
        live("window", "last 100 samples"),
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--batch", type=int, default=8, help="trials per training step")
    a = p.parse_args(argv)
    emit(rows(a.quick, a.threads, a.batch), a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
