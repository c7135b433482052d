"""Training-sampler benchmark: scored samples per second, windows sampler vs whole trials.

Both modes train the default 100/75/50 model on the same small synthetic dataset (written to
a temporary directory: 25 classes x 2 trials of 2721 samples), in the
same run, steps interleaved (one step of each per round, so a load change hits both alike),
with the precision ``propanom-train`` would pick (``--precision auto``):

- ours: ``--sampler windows``, 256 windows of 100 samples per step (windows.WindowSampler,
  half placed on labeled anomalies), each scoring its last 50;
- baseline: ``--sampler trials``, 8 whole trials per step cut into 100/50 staggered windows
  (each sample computed twice, scored once).

A step is data loading (from the memory-mapped dataset) + forward + backward + Adam; the rate
is scored samples over its wall time, median over the rounds (round 0 is warm-up).

Target: windows >= 0.9x trials. Both compute 100 window positions per 50 scored samples
(each scored sample needs its 50 samples of warm-up context), so the compute per scored
sample is the same by design; what the windows sampler changes is which samples are scored
(docs/classifier.md, "Window-sampled training"). The row checks it costs no throughput
(windows of different starts need a gather of the per-sample normalization statistics and
random reads of the memory-mapped set).

A second row checks issue 13's limit, that the shipped monitor model trains in <= 60 minutes
on this machine: the recipe in ``models/propanom-monitor-lstm.pt``'s header (batch size,
windows per epoch, inputs, validation trials) timed here on synthetic data of the same shape
(optimizer steps, and validation per trial), times the epochs it took to reach the shipped
(selected) epoch. Beside it, the time the header recorded when the model was trained.

Usage: ``.venv/bin/python bench/bench_train.py [--quick] [--json PATH] [--threads N]``
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from _table import Row, add_arguments, emit, row
from propanom_classify.dataset import Dataset
from propanom_classify.model import LSTMNet, sample_stats
from propanom_classify.training import train
from propanom_classify.windows import WindowSampler, WindowScheme
from propanom_sim.catalog import N_SAMPLES, NOMINAL

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # test support
from synthetic import write_synthetic_dataset, write_synthetic_valve_dataset


def _net(ds: Dataset) -> LSTMNet:
    """The default model, per-sample normalization over all nominal trials of the set."""
    torch.manual_seed(0)
    net = LSTMNet(norm_samples=ds.n_samples)
    net.set_normalization(*sample_stats(ds.sensors, np.flatnonzero(ds.class_ids == NOMINAL)))
    return net


def rates(ds: Dataset, rounds: int, bf16: bool) -> dict[str, float]:
    """Median scored samples/s of a trials step and a windows step, interleaved."""
    labels = ds.labels("truth")
    idx = np.arange(ds.n_trials)
    inputs = ds.inputs("sensors")
    scheme = WindowScheme()
    sampler = WindowSampler(labels, idx)
    draw = sampler.draw(256 * (rounds + 1), np.random.default_rng(0))
    rng = np.random.default_rng(1)
    states = {}
    for name in ("trials", "windows"):
        net = _net(ds)
        states[name] = (net, torch.optim.Adam(net.parameters(), lr=1e-3), [])
    for r in range(rounds + 1):
        for name, (net, opt, out) in states.items():
            t0 = time.perf_counter()
            if name == "trials":
                x, y = train._load(inputs, labels, np.sort(rng.choice(idx, 8, False)), "cpu")
                loss, n = train.scored_loss(net, x, y, scheme, bf16=bf16)
            else:
                wb = draw[256 * r : 256 * (r + 1)].sorted()
                x, y, st = train.load_windows(inputs, labels, wb, sampler.length, "cpu")
                loss, n = train.window_loss(net, x, y, st, bf16=bf16)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if r:
                out.append(n / (time.perf_counter() - t0))
    return {name: float(np.median(s[2])) for name, s in states.items()}


SHIPPED_MODEL = Path(__file__).resolve().parents[1] / "models" / "propanom-monitor-lstm.pt"


def shipped_recipe_row(quick: bool) -> Row:
    """Projected wall time of the shipped monitor model's training on this machine."""
    from propanom_classify.modelfile import read_header

    header = read_header(SHIPPED_MODEL)
    tr, cfg = header["training"], header["training"]["config"]
    best, n_val = int(header["metrics"]["best_epoch"]), int(tr["n_val_trials"])
    batch, n_windows = int(cfg["batch_size"]), int(cfg["windows_per_epoch"])
    rounds = 5 if quick else 15
    with tempfile.TemporaryDirectory(prefix="bench-train-") as tmp:
        ds = write_synthetic_valve_dataset(f"{tmp}/ds", trials_per_class=2)
        inputs = ds.inputs(cfg["inputs"])
        labels = ds.labels("truth")
        torch.manual_seed(0)
        net = LSTMNet(len(inputs.names), cfg["hidden"], norm_samples=ds.n_samples)
        nominal = np.flatnonzero(ds.class_ids == NOMINAL)
        net.set_normalization(*sample_stats(inputs, nominal))
        opt = torch.optim.Adam(net.parameters(), lr=float(cfg["lr"]))
        sampler = WindowSampler(labels, np.arange(ds.n_trials))
        draw = sampler.draw(batch * (rounds + 1), np.random.default_rng(0))
        steps = []
        for r in range(rounds + 1):
            t0 = time.perf_counter()
            wb = draw[batch * r : batch * (r + 1)].sorted()
            x, y, st = train.load_windows(inputs, labels, wb, sampler.length, "cpu")
            loss, _ = train.window_loss(net, x, y, st)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if r:
                steps.append(time.perf_counter() - t0)
        k = 8 if quick else 25
        t0 = time.perf_counter()
        train.validate(
            net, ds, labels, np.arange(k), WindowScheme(), batch_size=8, device="cpu", inputs=inputs
        )
        val_per_trial = (time.perf_counter() - t0) / k
    epoch_s = n_windows / batch * float(np.median(steps)) + n_val * val_per_trial
    projected = best * epoch_s
    return row(
        f"classifier: the shipped monitor model's training recipe ({n_windows} windows of "
        f"{batch} per epoch, {len(header['inputs'])} inputs, {n_val} validation trials) to its "
        f"selected epoch {best}, projected",
        f"{projected / 60:.1f} min ({epoch_s:.1f} s per epoch here)",
        f"{tr['seconds'] / 60:.1f} min recorded when it was trained",
        None,
        "<= 60 min on this machine",
        projected <= 3600.0,
    )


def rows(quick: bool = True, threads: int | None = None) -> list[Row]:
    """Windows-sampler vs whole-trial training throughput, on all cores and on 1 thread."""
    n = threads or os.cpu_count() or 1
    precision = train.resolve_precision("auto", "cpu")
    rounds = 5 if quick else 12
    out = []
    with tempfile.TemporaryDirectory(prefix="bench-train-") as tmp:
        ds = write_synthetic_dataset(f"{tmp}/ds", trials_per_class=2, n_samples=N_SAMPLES)
        for k in sorted({n, 1}, reverse=True):
            torch.set_num_threads(k)
            r = rates(ds, rounds, precision == "bf16")
            out.append(
                row(
                    f"classifier: training, windows sampler (256 x 100) vs whole trials "
                    f"(8 x 2721), {precision}, {k} thread{'s' * (k > 1)} (median of {rounds})",
                    f"{r['windows']:.0f} scored samples/s",
                    f"{r['trials']:.0f} scored samples/s",
                    r["windows"] / r["trials"],
                    ">= 0.9x (same compute per scored sample; the gain is what is scored)",
                    r["windows"] >= 0.9 * r["trials"],
                )
            )
    torch.set_num_threads(n)
    out.append(shipped_recipe_row(quick))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    p.add_argument("--threads", type=int, default=os.cpu_count())
    a = p.parse_args(argv)
    emit(rows(a.quick, a.threads), a.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
