"""propanom-demo: the main job, end to end on this machine in a few minutes.

1. Generates nominal runs of the digital twin as rosbag2 (mcap) bags (cached).
2. Fits the Mahalanobis-distance detector to them, reading the bags back (cached).
3. Runs the ground-station graph in one process (sim -> detector -> classifier when a model
   file exists) on an anomalous trial as fast as the graph allows, collecting every output.
4. Checks the live finals against the batch detector, writes the Fig. 8-style figure and
   prints a summary: injected window, first alarm, detection delay.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from propanom_sim import catalog

DEFAULT_MODEL = Path("models") / "propanom-lstm.pt"


def nominal_set(out: Path, n_trials: int, seed: int) -> list[Path]:
    """Generated nominal bags (resumes or reuses what is there)."""
    from propanom_sim import generate

    generate.generate(out, n_trials, seed, classes=[0], workers=os.cpu_count() or 1)
    return generate.shard_paths(out)


def fitted_detector(path: Path, bag_paths: Sequence[Path]):
    """The detector fitted to the nominal bags, cached at ``path``."""
    from propanom_detect import MDistanceDetector
    from propanom_sim import bags

    if path.is_file():
        return MDistanceDetector.load(path)
    sensors = np.stack([run.sensors for p in bag_paths for run in bags.read_runs(p)])
    print(f"fitting the detector on {len(sensors)} nominal runs read from {len(bag_paths)} bags")
    det = MDistanceDetector().fit(sensors, catalog.CHANNELS)
    det.save(path)
    return det


def run_graph(detector_file: Path, model_file: Path | None, class_id: int, seed: int):
    """One trial through sim, detector and classifier nodes in a private ROS context."""
    import rclpy
    from rclpy.context import Context

    from propanom_classify.pipeline import Pipeline

    context = Context()
    rclpy.init(context=context)
    try:
        pipeline = Pipeline(
            context,
            detector_file=detector_file,
            model_file=model_file,
            anomaly_class=class_id,
            seed=seed,
            real_time_factor=0.0,
            trial_id=f"demo-{class_id:02d}-{seed}",
        )
        try:
            return pipeline.run()
        finally:
            pipeline.close()
    finally:
        rclpy.try_shutdown(context=context)


def summarize(result, det) -> list[str]:
    """Readable lines: counts, live vs batch, injected window, first alarm, delay."""
    info = result.info
    n = catalog.N_SAMPLES
    lines = [
        f"trial {result.trial_id}: class {info.class_id} ({info.class_name}), "
        f"{n} samples through the graph in {result.wall_s:.1f} s "
        f"({n / result.wall_s:.0f} samples/s, {1250.0 / result.wall_s:.0f}x real time)",
        "messages: "
        + ", ".join(f"{k} {v}" for k, v in result.counts.items() if v and k != "/diagnostics"),
    ]
    batch = det.fractions(result.sensors[None], per_channel=False).overall[0]
    same = np.array_equal(batch, result.overall, equal_nan=True)
    lines.append(f"live final F_ovr equals the batch detector on the same samples: {same}")
    alarms = np.flatnonzero(result.overall > 1.0)
    if info.class_id:
        lines.append(f"injected: {info.anomaly_start:.2f} s to {info.anomaly_end:.2f} s")
        after = alarms[result.elapsed[alarms] >= info.anomaly_start]
        if len(after):
            t = result.elapsed[after[0]]
            lines.append(
                f"first alarm at or after the injection: {t:.2f} s "
                f"(delay {t - info.anomaly_start:.2f} s)"
            )
        else:
            lines.append("the detector raised no alarm at or after the injection")
    false_alarms = np.sum(result.overall[result.truth == 0] > 1.0)
    lines.append(
        f"alarms outside the injected window: {false_alarms} of {np.sum(result.truth == 0)} samples"
    )
    if result.probabilities is not None:
        top = np.argmax(result.probabilities, axis=1)
        reported = top[top > 0]
        first = catalog.CLASSES[reported[0]] if len(reported) else "none"
        lines.append(f"first anomaly class the classifier reported: {first}")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="propanom-demo", description=__doc__.split("\n")[0])
    parser.add_argument(
        "--class",
        dest="class_id",
        type=int,
        default=2,
        help="anomaly class of the live trial (default 2, SOV-TOW fail open)",
    )
    parser.add_argument("--seed", type=int, default=7, help="seed of the live trial")
    parser.add_argument("--nominal", type=int, default=200, help="nominal runs to fit on")
    parser.add_argument("--out", type=Path, default=Path("bags") / "demo")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    args = parser.parse_args(argv)
    try:
        catalog.class_by_id(args.class_id)
    except ValueError as exc:
        print(f"propanom-demo: error: {exc}", file=sys.stderr)
        return 2
    start = time.monotonic()
    paths = nominal_set(args.out / "nominal", args.nominal, seed=1)
    det_file = args.out / f"detector-{args.nominal}.npz"
    det = fitted_detector(det_file, paths)
    model = args.model if args.model.is_file() else None
    if model is None:
        print(f"no model file at {args.model}: running without the classifier")
    result = run_graph(det_file, model, args.class_id, args.seed)
    from propanom_classify.trial_figure import plot_trial_outputs

    panels = [("LSTM class probabilities (live)", result.probabilities)] if model else []
    figure = plot_trial_outputs(
        args.out / f"demo-class{args.class_id:02d}-seed{args.seed}.png",
        result.elapsed,
        result.sensors,
        result.overall,
        truth=result.truth,
        probabilities=panels,
        title=f"{result.trial_id}: {catalog.CLASSES[args.class_id]} (live graph output)",
    )
    for line in summarize(result, det):
        print(line)
    print(f"figure: {figure}")
    print(f"demo finished in {time.monotonic() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
