"""Fit and measure the operator state's confidence (:mod:`propanom_classify.confidence`).

``propanom-confidence --card CARD --fit`` simulates the study's validation split (the
trials of ``propanom-study``'s seed that its split set aside for model selection, none used
for training), assesses them with the card's monitor and writes the isotonic calibration of
the named samples into the card (``confidence``). ``propanom-confidence --card CARD
--evaluate --seed S --out FILE.json`` measures, on fresh seeds, the expected calibration
error over the named samples, pooled and per class, beside the uncalibrated probability's.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from propanom_classify._cli import Parser, json_default, run_main
from propanom_classify.confidence import (
    ECE_BINS,
    expected_calibration_error,
    fit_confidence,
    named_samples,
)
from propanom_classify.monitor import DEFAULT_CARD, Monitor, load_monitor, run_inputs
from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.data.dataset import DEFAULT_FRACTIONS, stratified_split

#: The study's set (propanom-study's defaults): its validation split is the fitting set.
STUDY_SEED, STUDY_TRIALS, STUDY_NOMINAL_WEIGHT = 1301, 4200, 4


def validation_plan(
    seed: int = STUDY_SEED, trials: int = STUDY_TRIALS, nominal_weight: int = STUDY_NOMINAL_WEIGHT
) -> list[tuple[int, int]]:
    """(class_id, seed) of the study's validation split (as ``propanom-study`` splits it)."""
    from propanom_classify.studies.study_data import class_plan

    plan = class_plan(trials, seed, nominal_weight=nominal_weight)
    split, _ = stratified_split(np.array([c for _, c, _ in plan]), 0, DEFAULT_FRACTIONS)
    return [(plan[i][1], plan[i][2]) for i in sorted(split["val"])]


def fresh_plan(seed: int, per_class: int, nominal: int) -> list[tuple[int, int]]:
    """(class_id, seed): every trained fault ``per_class`` times and ``nominal`` nominal runs,
    seeds drawn from ``seed``."""
    classes = [c for c in range(1, catalog.N_CLASSES) for _ in range(per_class)] + [0] * nominal
    ss = np.random.SeedSequence([int(seed), 21])
    return [
        (c, int(s >> 1))
        for c, s in zip(classes, ss.generate_state(len(classes), np.uint64), strict=True)
    ]


_REFERENCE = None


def _inputs(job: tuple[int, int]) -> tuple[str, np.ndarray]:
    c, s = job
    return run_inputs(simulate(sample_settings(c, s)), _REFERENCE)


def _init(reference) -> None:
    global _REFERENCE
    _REFERENCE = reference


def assess_plan(monitor: Monitor, plan: Sequence[tuple[int, int]], workers: int = 2) -> list:
    """The monitor's assessments of the plan's twin runs (simulated on ``workers`` processes)."""
    with ProcessPoolExecutor(
        workers, initializer=_init, initargs=(monitor.stroke_reference,)
    ) as ex:
        pairs = list(ex.map(_inputs, plan, chunksize=4))
    return monitor.assess(pairs)


def fit(args: argparse.Namespace) -> dict:
    card_path = Path(args.card)
    monitor = load_monitor(card_path)
    plan = validation_plan()
    runs = assess_plan(monitor, plan, args.workers)
    p, right, _ = named_samples(
        [a.state for a in runs], [a.proba for a in runs], [c for c, _ in plan]
    )
    made_by = "propanom-confidence " + " ".join(map(shlex.quote, sys.argv[1:]))
    calibration = fit_confidence(p, right, made_by)
    card = json.loads(card_path.read_text())
    card["confidence"] = calibration.to_dict()
    card_path.write_text(json.dumps(card, indent=1) + "\n")
    return {
        "card": str(card_path),
        "n_runs": len(plan),
        "n_named": int(p.size),
        "right": float(right.mean()) if right.size else None,
        "ece_validation": expected_calibration_error(calibration(p), right),
        "ece_validation_uncalibrated": expected_calibration_error(p, right),
    }


def evaluate(args: argparse.Namespace) -> dict:
    monitor = load_monitor(args.card)
    plan = fresh_plan(args.seed, args.per_class, args.nominal)
    runs = assess_plan(monitor, plan, args.workers)
    class_ids = [c for c, _ in plan]
    p, right, cls = named_samples([a.state for a in runs], [a.proba for a in runs], class_ids)
    conf = np.concatenate([a.confidence[a.state > 0] for a in runs])
    per_class = {}
    for c in range(catalog.N_CLASSES):
        sel = cls == c
        if sel.any():
            per_class[catalog.CLASSES[c]] = {
                "n_named": int(sel.sum()),
                "right": float(right[sel].mean()),
                "mean_confidence": float(conf[sel].mean()),
                "ece": expected_calibration_error(conf[sel], right[sel]),
            }
    return {
        "seed": args.seed,
        "n_runs": len(plan),
        "n_named": int(p.size),
        "right": float(right.mean()) if right.size else None,
        "mean_confidence": float(conf.mean()) if conf.size else None,
        "ece": expected_calibration_error(conf, right),
        "ece_uncalibrated": expected_calibration_error(p, right),
        "bins": ECE_BINS,
        "per_class": per_class,
        "reliability": reliability(conf, right),
        "reliability_uncalibrated": reliability(p, right),
    }


def reliability(confidence: np.ndarray, right: np.ndarray) -> list[dict]:
    """Per equal-width confidence bin: its samples, mean confidence, fraction right."""
    bins = np.clip((confidence * ECE_BINS).astype(int), 0, ECE_BINS - 1)
    return [
        {
            "bin": [b / ECE_BINS, (b + 1) / ECE_BINS],
            "n": int((bins == b).sum()),
            "confidence": float(confidence[bins == b].mean()),
            "right": float(right[bins == b].mean()),
        }
        for b in np.unique(bins)
    ]


def reliability_figure(out: dict, path: Path) -> Path:
    """The reliability diagram of an evaluation: per confidence bin, the fraction right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 4.6))
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="perfectly calibrated")
    for key, label, style in (
        (
            "reliability_uncalibrated",
            f"classifier's P(class), ECE {out['ece_uncalibrated']:.3f}",
            "s-",
        ),
        ("reliability", f"calibrated confidence, ECE {out['ece']:.3f}", "o-"),
    ):
        rows = out[key]
        ax.plot([r["confidence"] for r in rows], [r["right"] for r in rows], style, label=label)
    ax.set_xlabel("confidence shown (mean per bin of 0.1)")
    ax.set_ylabel("fraction of named samples right (confusable set)")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_title(
        f"{out['n_named']} named samples of {out['n_runs']} fresh runs (seed {out['seed']})",
        fontsize=9,
    )
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def build_parser():
    p = Parser(prog="propanom-confidence", description=__doc__.splitlines()[0])
    p.add_argument("--card", default=str(DEFAULT_CARD), help="the monitor card")
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument(
        "--fit", action="store_true", help="fit on the validation split, into the card"
    )
    mode.add_argument("--evaluate", action="store_true", help="measure on fresh seeds")
    p.add_argument("--seed", type=int, default=0, help="--evaluate: the fresh seeds' seed")
    p.add_argument("--per-class", type=int, default=3)
    p.add_argument("--nominal", type=int, default=60)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=None, help="write the figures here (JSON)")
    p.add_argument("--figure", type=Path, default=None, help="--evaluate: the reliability diagram")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_main("propanom-confidence", lambda: _main(args))


def _main(args: argparse.Namespace) -> int:
    out = fit(args) if args.fit else evaluate(args)
    if args.figure is not None and not args.fit:
        reliability_figure(out, args.figure)
    text = json.dumps(out, indent=1, default=json_default)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(
        text
        if args.fit
        else json.dumps(
            {k: v for k, v in out.items() if k != "per_class"}, indent=1, default=json_default
        )
    )
    return 0
