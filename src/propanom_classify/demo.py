"""propanom-demo: the main job, end to end on this machine in a few minutes.

1. Builds what is missing: nominal runs of the digital twin generated as rosbag2 (mcap) bags
   and the Mahalanobis-distance detector fitted to them (both cached under ``--out``); the
   shipped LSTM model (``models/``) when it is there.
2. Runs the ground-station graph in one process on an anomalous trial as fast as the graph
   allows (sim -> detector -> classifier), recording every topic into a bag.
3. Replays that bag through the detector and classifier and checks that the replay gives
   the same sensor values, detection fractions and class probabilities.
4. Writes the Fig. 8-style figure and prints the summary.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from propanom_classify import pipeline
from propanom_sim import catalog


def nominal_set(out: Path, n_trials: int, seed: int) -> list[Path]:
    """Generated nominal bags (resumes or reuses what is there)."""
    from propanom_sim import generate

    generate.generate(out, n_trials, seed, classes=[0], workers=os.cpu_count() or 1)
    return generate.shard_paths(out)


def fitted_detector(path: Path, bag_paths: Sequence[Path]) -> Path:
    """The detector fitted to the nominal bags, cached at ``path``."""
    if not path.is_file():
        from propanom_detect import MDistanceDetector
        from propanom_sim import bags

        sensors = np.stack([run.sensors for p in bag_paths for run in bags.read_runs(p)])
        print(f"fitting the detector on {len(sensors)} nominal runs from {len(bag_paths)} bags")
        MDistanceDetector().fit(sensors, catalog.CHANNELS).save(path)
    return path


def same_outputs(a: pipeline.PipelineResult, b: pipeline.PipelineResult) -> dict[str, bool]:
    checks = {
        "sensor values": a.sensors.tobytes() == b.sensors.tobytes(),
        "detection fractions": np.array_equal(a.overall, b.overall, equal_nan=True),
    }
    if a.probabilities is not None and b.probabilities is not None:
        checks["class probabilities"] = np.array_equal(a.probabilities, b.probabilities)
    return checks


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
    parser.add_argument("--model", type=Path, default=pipeline.DEFAULT_MODEL)
    args = parser.parse_args(argv)
    try:
        catalog.class_by_id(args.class_id)
    except ValueError as exc:
        print(f"propanom-demo: error: {exc}", file=sys.stderr)
        return 2
    start = time.monotonic()
    paths = nominal_set(args.out / "nominal", args.nominal, seed=1)
    detector = fitted_detector(args.out / f"detector-{args.nominal}.npz", paths)
    model = args.model if args.model.is_file() else None
    if model is None:
        print(f"no model file at {args.model}: running without the classifier")

    recording = args.out / f"run-class{args.class_id:02d}-seed{args.seed}"
    shutil.rmtree(recording, ignore_errors=True)
    print(f"live graph: sim -> detector{' -> classifier' if model else ''}, recording {recording}")
    live = pipeline.run_once(
        detector,
        model,
        view=sys.stderr.isatty(),
        anomaly_class=args.class_id,
        seed=args.seed,
        record=recording,
    )
    for line in pipeline.summary_lines(pipeline.summarize(live)):
        print("  " + line)

    print(f"replay of {recording} through the detector{' and classifier' if model else ''}")
    replayed = pipeline.run_once(detector, model, replay=recording)
    for what, same in same_outputs(live, replayed).items():
        print(f"  replay reproduces the live {what}: {same}")
    figure = pipeline.plot_result(
        live, args.out / f"demo-class{args.class_id:02d}-seed{args.seed}.png"
    )
    print(f"figure: {figure}")
    print(f"demo finished in {time.monotonic() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
