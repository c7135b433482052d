"""Benchmark of the one-process ground-station graph (sim -> detector -> classifier).

    .venv/bin/python bench/bench_pipeline.py [--quick] [--model FILE]

Rows, measured in this run on this machine:
- the highest real-time factor the graph sustains with zero drops: the graph at --rate 0
  (each sample through every node before the next is published), checked to have one final
  DetectionFractions and one ClassProbabilities per sample; the target is 200x;
- the same graph paced at 200x real time: whether it keeps up (wall time vs 1250 s / 200);
- end-to-end latency at 1x, sensor stamp to ClassProbabilities received, p50 and p99 (the
  sim stamps samples with the wall clock at 1x); target p99 < 20 ms.
The classifier is the shipped model, or an untrained network of the same size (latency
depends on the architecture, not the weights).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("NUMBA_NUM_THREADS", "1")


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

    from propanom_classify.pipeline import Pipeline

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


def rows(quick: bool = True, model: Path | None = None) -> list[dict]:
    from propanom_sim import catalog, interfaces

    tmp = Path(tempfile.mkdtemp(prefix="bench-pipe-"))
    detector = _detector(tmp / "det.npz", 30 if quick else 200)
    model = _model(tmp / "model.pt", model or Path("models") / "propanom-lstm.pt")
    n = catalog.N_SAMPLES

    full = _run(detector, model, 0.0)
    complete = all(
        full.counts[t.name] == n for t in (interfaces.DETECTION, interfaces.CLASSIFICATION)
    )
    max_rtf = catalog.DURATION / full.wall_s if complete else 0.0

    paced = _run(detector, model, 200.0)
    paced_ok = all(
        paced.counts[t.name] == n for t in (interfaces.DETECTION, interfaces.CLASSIFICATION)
    )
    achieved = catalog.DURATION / paced.wall_s if paced_ok else 0.0

    samples = 40 if quick else 200  # at 1x: 0.46 s each
    realtime = _run(detector, model, 1.0, stop_after=samples)
    lat = realtime.stamp_latency_s[np.isfinite(realtime.stamp_latency_s)] * 1e3
    return [
        {
            "what": "pipeline max real-time factor, zero drops",
            "project": max_rtf,
            "baseline": 1.0,
            "ratio": max_rtf,
            "target": ">= 200x (435 samples/s)",
        },
        {
            "what": "pipeline paced at 200x: achieved factor",
            "project": achieved,
            "baseline": 200.0,
            "ratio": achieved / 200.0,
            "target": "keeps up (ratio 1.0)",
        },
        {
            "what": f"latency at 1x, p50 ms ({len(lat)} samples)",
            "project": np.percentile(lat, 50),
            "baseline": 20.0,
            "ratio": 20.0 / np.percentile(lat, 50),
            "target": "p99 < 20 ms",
        },
        {
            "what": "latency at 1x, p99 ms",
            "project": np.percentile(lat, 99),
            "baseline": 20.0,
            "ratio": 20.0 / np.percentile(lat, 99),
            "target": "< 20 ms",
        },
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--model", type=Path, default=None)
    args = parser.parse_args(argv)
    start = time.monotonic()
    for row in rows(args.quick, args.model):
        print(
            f"{row['what']:<48} {row['project']:>9.2f} {row['baseline']:>9.2f} "
            f"{row['ratio']:>7.2f}x  {row['target']}"
        )
    print(f"({time.monotonic() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
