"""propanom-fit-detector and propanom-relabel: the detector's command-line tools.

``propanom-fit-detector SOURCE... --out FILE`` fits the detector to nominal runs, read from a
dataset (its training split by default) or from bags (every nominal run in them).
``propanom-relabel DATASET --detector FILE`` scores every anomalous trial of a dataset,
stores the detector-corrected labels as the dataset's ``relabeled`` label set and reports,
per class, how much of the injected window the detector did not see and how far it extended
it. Both exit non-zero with one readable line on bad input. What they run is library code:
:func:`propanom_detect.nominal.nominal_sensors` and :func:`propanom_detect.relabel.relabel_dataset`
(re-exported here under their old names).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from propanom_detect.detector import MDistanceDetector
from propanom_detect.nominal import nominal_sensors
from propanom_detect.relabel import relabel_dataset
from propanom_sim import catalog
from propanom_sim.batch import parallel
from propanom_sim.cli import Parser

__all__ = ["fit_main", "nominal_sensors", "relabel_dataset", "relabel_main"]


def _progress_bar(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="trial")


def fit_main(argv: Sequence[str] | None = None) -> int:
    parser = Parser(
        prog="propanom-fit-detector", description="Fit the M-distance detector to nominal runs."
    )
    parser.add_argument("sources", nargs="+", type=Path, help="datasets, bags or folders of bags")
    parser.add_argument("--out", type=Path, required=True, help="detector file to write (.npz)")
    parser.add_argument(
        "--split",
        default="train",
        choices=("train", "val", "test", "all"),
        help="dataset split to fit on (default train)",
    )
    parser.add_argument("--windows", type=int, nargs="+", default=[1, 20, 100])
    parser.add_argument("--strides", type=int, nargs="+", default=[1, 1, 5])
    parser.add_argument("--theta", type=float, default=1e-4)
    parser.add_argument("--p-star", type=float, default=0.99)
    parser.add_argument(
        "--cutoff-folds",
        type=int,
        default=5,
        help="cross-fitted cutoffs (0: in-sample, as the paper)",
    )
    parser.add_argument("--max-trials", type=int, default=0, help="use at most this many")
    parallel.add_arguments(parser)
    args = parser.parse_args(argv)
    pool = parallel.TaskPool(scheduler=args.scheduler)
    try:
        sensors, origin = nominal_sensors(args.sources, args.split, args.max_trials)
        det = MDistanceDetector(
            windows=args.windows,
            strides=args.strides,
            theta=args.theta,
            p_star=args.p_star,
            cutoff_folds=args.cutoff_folds,
        )
        start = time.perf_counter()
        with pool, _progress_bar(len(det.specs), "fit windows") as bar:
            parallel.say_where("propanom-fit-detector", pool)
            det.fit(sensors, catalog.CHANNELS, progress=bar.update, pool=pool)
        det.save(args.out)
    except (ValueError, OSError, parallel.SchedulerError) as exc:
        print(f"propanom-fit-detector: error: {exc}", file=sys.stderr)
        return 1
    parallel.say_retries("propanom-fit-detector", pool)
    print(
        f"fitted on {len(sensors)} nominal trials in {time.perf_counter() - start:.1f} s "
        f"from {'; '.join(origin)} -> {args.out}"
    )
    return 0


def relabel_main(argv: Sequence[str] | None = None) -> int:
    parser = Parser(
        prog="propanom-relabel", description="Correct a dataset's labels with the detector."
    )
    parser.add_argument("dataset", type=Path, help="dataset written by propanom-bag2data")
    parser.add_argument("--detector", type=Path, required=True, help="detector file")
    parser.add_argument("--report", type=Path, help="write the per-class report as JSON here")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parallel.add_arguments(parser)
    args = parser.parse_args(argv)
    pool = parallel.TaskPool(scheduler=args.scheduler)
    try:
        detector = MDistanceDetector.load(args.detector)
        with pool:
            parallel.say_where("propanom-relabel", pool)
            report, seconds = relabel_dataset(
                args.dataset, detector, progress=not args.quiet, pool=pool
            )
    except (ValueError, OSError, parallel.SchedulerError) as exc:
        print(f"propanom-relabel: error: {exc}", file=sys.stderr)
        return 1
    parallel.say_retries("propanom-relabel", pool)
    print(report.to_table())
    print(f"relabeled {args.dataset} in {seconds:.1f} s")
    if args.report:
        args.report.write_text(
            json.dumps({"seconds": seconds, "classes": report.as_dicts()}, indent=1, default=float)
        )
    return 0
