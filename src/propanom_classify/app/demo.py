"""propanom-demo: the main job, end to end on this machine in a few minutes.

1. Loads the monitor card (the shipped one, models/propanom-monitor.json); its detector is
   refitted from the twin on first use and cached (about a minute, once). Without a card it
   builds the paper's parts instead: nominal runs of the digital twin generated as rosbag2
   (mcap) bags and the Mahalanobis-distance detector fitted to them (cached under ``--out``),
   with the shipped LSTM (``models/propanom-lstm.pt``).
2. Runs the ground-station graph in one process on an anomalous trial as fast as the graph
   allows (sim -> detector -> classifier -> monitor, all three the card's), recording every
   topic into a bag.
3. Replays that bag through the graph and checks that the replay gives the same sensor
   values, detection fractions, class probabilities and operator states.
4. Writes the Fig. 8-style figure, prints the summary and says whether the first reported
   class is the injected one.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from propanom_classify.app import pipeline
from propanom_classify.monitor import DEFAULT_CARD, load_monitor
from propanom_sim import catalog, cli


def nominal_set(out: Path, n_trials: int, seed: int) -> list[Path]:
    """Generated nominal bags (resumes or reuses what is there)."""
    from propanom_sim.batch import generate

    generate.generate(out, n_trials, seed, classes=[0], workers=os.cpu_count() or 1)
    return generate.shard_paths(out)


def fitted_detector(path: Path, bag_paths: Sequence[Path]) -> Path:
    """The detector fitted to the nominal bags, cached at ``path``."""
    if not path.is_file():
        from propanom_detect import MDistanceDetector
        from propanom_sim.bag import bags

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
    if a.state is not None and b.state is not None:
        checks["operator states"] = np.array_equal(a.state, b.state)
    return checks


def verdict(result: pipeline.PipelineResult, class_id: int) -> str:
    """One line: what the operator was told first, against the injected fault."""
    if result.state is None:
        return "no monitor: no operator state"
    reported = result.state[result.state > 0]
    if reported.size == 0:
        return f"the monitor reported no class; injected: {catalog.CLASSES[class_id]}"
    first = int(reported[0])
    k = int(np.flatnonzero(result.state > 0)[0])
    ok = first in catalog.confusable_set(class_id) if first != class_id else True
    how = "right" if first == class_id else ("within its confusable set" if ok else "wrong")
    return (
        f"first reported class: {first} {catalog.CLASSES[first]} at sample {k}; "
        f"injected: {class_id} {catalog.CLASSES[class_id]}: {how}"
    )


def main(argv: Sequence[str] | None = None) -> int:
    parser = cli.Parser(prog="propanom-demo", description=__doc__.split("\n")[0])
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
    parser.add_argument("--monitor", type=Path, default=DEFAULT_CARD, help="monitor card")
    parser.add_argument(
        "--console",
        action="store_true",
        help="serve the web console during the live run, print its URL",
    )
    args = parser.parse_args(argv)
    try:
        catalog.class_by_id(args.class_id)
    except ValueError as exc:  # --class names no class: a usage error
        cli.fail("propanom-demo", f"--class: {exc}")
        return cli.USAGE
    start = time.monotonic()
    card = args.monitor if args.monitor.is_file() else None
    detector = model = None
    if card is None:  # the paper's parts alone: a detector fitted on generated bags
        print(f"no monitor card at {args.monitor}: the detector and classifier alone, no state")
        paths = nominal_set(args.out / "nominal", args.nominal, seed=1)
        detector = fitted_detector(args.out / f"detector-{args.nominal}.npz", paths)
        model = args.model if args.model.is_file() else None
        if model is None:
            print(f"no model file at {args.model}: running without the classifier")
        graph = "sim -> detector" + (" -> classifier" if model else "")
    else:
        load_monitor(card)  # refits and caches its detector on first use, saying so
        graph = f"sim -> detector -> classifier -> monitor, all of the card {card}"

    recording = args.out / f"run-class{args.class_id:02d}-seed{args.seed}"
    shutil.rmtree(recording, ignore_errors=True)
    print(f"live graph: {graph}; recording {recording}")
    live = pipeline.run_once(
        detector,
        model,
        view=sys.stderr.isatty(),
        anomaly_class=args.class_id,
        seed=args.seed,
        record=recording,
        monitor_card=card,
        web_console=args.console,
    )
    for line in pipeline.summary_lines(pipeline.summarize(live)):
        print("  " + line)

    print(f"replay of {recording} through the same graph")
    replayed = pipeline.run_once(detector, model, replay=recording, monitor_card=card)
    for what, same in same_outputs(live, replayed).items():
        print(f"  replay reproduces the live {what}: {same}")
    figure = pipeline.plot_result(
        live, args.out / f"demo-class{args.class_id:02d}-seed{args.seed}.png"
    )
    print(f"figure: {figure}")
    if args.console:
        print(f"the recording in the web console: propanom-console --bag {recording}")
    print(verdict(live, args.class_id))
    print(f"demo finished in {time.monotonic() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
