"""Benchmark of the one-process ground-station graph (sim -> detector -> classifier).

    .venv/bin/python bench/bench_pipeline.py [--quick] [--json PATH] [--model FILE]

Rows, measured in this run on this machine:
- the highest real-time factor the graph sustains with zero drops: the graph at --rate 0
  (each sample through every node before the next is published), checked to have one final
  DetectionFractions and one ClassProbabilities per sample; the target is 200x;
- the same graph paced at 200x real time: whether it keeps up (streaming time vs 1250 s / 200);
  both factors are timed from the first sensor frame to the last output (the start-up before
  it, node discovery and waiting for subscribers, is reported beside the first);
- end-to-end latency at 1x, sensor stamp to ClassProbabilities received, p50 and p99 (the
  sim stamps samples with the wall clock at 1x); target p99 < 20 ms.
The classifier is the shipped model, or an untrained network of the same size (latency
depends on the architecture, not the weights). No baseline is measured here: the rows are
checked against their targets only (ratio "—").
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np

from _table import Row, add_arguments, emit, row

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
PACED = 200.0  # the target real-time factor


def _detector(path: Path, n_nominal: int) -> Path:
    from propanom_detect import MDistanceDetector
    from propanom_sim import catalog, sample_settings, simulate

    x = np.stack([simulate(sample_settings(0, 50_000 + s)).sensors for s in range(n_nominal)])
    MDistanceDetector().fit(x, catalog.CHANNELS).save(path)
    return path


def _model(path: Path, shipped: Path) -> Path:
    if shipped.is_file():
        return shipped
    import torch

    from propanom_classify.model import LSTMNet
    from propanom_classify.modelfile import build_header, save_model
    from propanom_classify.windows import WindowScheme
    from propanom_sim import sample_settings, simulate

    torch.manual_seed(0)
    net = LSTMNet()
    x = simulate(sample_settings(0, 1)).sensors
    net.set_normalization(x.mean(axis=0), x.std(axis=0))
    save_model(path, net, build_header(net, WindowScheme()))
    return path


def _run(detector: Path, model: Path, rate: float, stop_after: int = 0):
    import rclpy
    from rclpy.context import Context

    from propanom_classify.app.pipeline import Pipeline

    context = Context()
    rclpy.init(context=context)
    try:
        p = Pipeline(
            context,
            detector_file=detector,
            model_file=model,
            anomaly_class=21,
            seed=7,
            real_time_factor=rate,
        )
        try:
            return p.run(timeout_s=1800, stop_after=stop_after)
        finally:
            p.close()
    finally:
        rclpy.try_shutdown(context=context)


def rows(quick: bool = True, model: Path | None = None) -> list[Row]:
    """Max real-time factor, keeping up at 200x, latency at 1x (no baseline: targets only)."""
    from propanom_sim import catalog
    from propanom_sim.ros import interfaces

    n = catalog.N_SAMPLES
    outputs = (interfaces.DETECTION, interfaces.CLASSIFICATION)
    with tempfile.TemporaryDirectory(prefix="bench-pipe-") as tmp:
        detector = _detector(Path(tmp) / "det.npz", 30 if quick else 200)
        model = _model(Path(tmp) / "model.pt", model or Path("models") / "propanom-lstm.pt")

        full = _run(detector, model, 0.0)
        complete = all(full.counts[t.name] == n for t in outputs)
        # Streaming rate, first frame to last output; start-up (discovery) is in wall_s.
        max_rtf = catalog.DURATION / full.stream_s if complete else 0.0

        paced = _run(detector, model, PACED)
        paced_ok = all(paced.counts[t.name] == n for t in outputs)
        achieved = catalog.DURATION / paced.stream_s if paced_ok else 0.0

        samples = 100 if quick else 200  # at 1x: 0.46 s each
        realtime = _run(detector, model, 1.0, stop_after=samples)
    lat = realtime.stamp_latency_s[np.isfinite(realtime.stamp_latency_s)] * 1e3
    p50, p99 = np.percentile(lat, 50), np.percentile(lat, 99)
    none = "— (none measured)"
    return [
        row(
            "pipeline sim → detector → classifier: max real-time factor, zero drops",
            f"{max_rtf:.0f}x real time ({max_rtf / catalog.SAMPLE_PERIOD:.0f} samples/s; "
            f"{full.wall_s - full.stream_s:.1f} s start-up before)",
            none,
            None,
            f">= {PACED:.0f}x ({PACED / catalog.SAMPLE_PERIOD:.0f} samples/s)",
            max_rtf >= PACED,
        ),
        row(
            f"pipeline paced at {PACED:.0f}x: achieved factor",
            f"{achieved:.0f}x ({achieved / PACED:.1%} of the pace)",
            none,
            None,
            "keeps up (>= 99 % of the pace)",
            achieved >= 0.99 * PACED,
        ),
        row(
            f"pipeline latency at 1x, sensor stamp to class probabilities ({len(lat)} samples)",
            f"p50 {p50:.1f} ms, p99 {p99:.1f} ms",
            none,
            None,
            "p99 < 20 ms",
            p99 < 20,
        ),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--model", type=Path, default=None)
    args = parser.parse_args(argv)
    emit(rows(args.quick, args.model), args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
