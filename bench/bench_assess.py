"""Benchmark of the batch monitor: ``Monitor.assess`` on 72 simulated runs (3 of each trained
class) against the LSTM's forward pass alone on the same runs' inputs, measured in the same
run, and the valve features' compiled kernel against the plain-Python extractor it replaced.

    .venv/bin/python bench/bench_assess.py [--quick] [--json PATH]

Target (issue 21, item 6): ``assess`` costs at most 1.5x the model's forward pass (before the
kernel: 6-9x, the valve features being most of it). ``--quick``: 24 runs (1 per class).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from _table import Row, main, row

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the oracle


def _best(f, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def rows(quick: bool = True) -> list[Row]:
    import torch

    import valve_features_oracle as oracle
    from propanom_classify.monitor import load_monitor, run_inputs
    from propanom_sim import catalog, sample_settings, simulate
    from propanom_sim.twin.instruments import ValveTelemetry
    from propanom_sim.twin.valve_features import valve_features

    torch.set_num_threads(2)
    per_class = 1 if quick else 3
    trials = [
        simulate(sample_settings(c, 61000 + 100 * c + i))
        for c in range(1, catalog.N_CLASSES)
        for i in range(per_class)
    ]
    monitor = load_monitor(say=lambda _: None)
    monitor.assess(trials[:2])  # warm: numba, torch
    x = np.stack([run_inputs(t, monitor.stroke_reference)[1] for t in trials])
    clf_x = x[..., monitor._clf_cols]
    t_assess = _best(lambda: monitor.assess(trials), 3)
    t_model = _best(lambda: monitor.classifier.predict_proba(clf_x), 3)
    runs = [(ValveTelemetry.from_trial(t), t.sensors) for t in trials]
    t_kernel = _best(lambda: [valve_features(a, b) for a, b in runs], 3)
    t_python = _best(lambda: [oracle.valve_features(a, b) for a, b in runs[:4]], 1) * len(runs) / 4
    n = len(trials)
    ratio = t_assess / t_model
    return [
        row(
            f"Monitor.assess on {n} runs (valve features, detector, LSTM, state, reason)",
            f"{1e3 * t_assess / n:.0f} ms a run",
            f"{1e3 * t_model / n:.0f} ms a run: the LSTM's forward pass alone",
            1.0 / ratio,
            "assess <= 1.5x the forward pass",
            ratio <= 1.5,
        ),
        row(
            "valve features of a run, compiled kernel (bit for bit the Python extractor's)",
            f"{1e3 * t_kernel / n:.1f} ms",
            f"{1e3 * t_python / n:.0f} ms: the plain-Python extractor",
            t_python / t_kernel,
            "—",
        ),
    ]


if __name__ == "__main__":
    raise SystemExit(main(rows, __doc__))
