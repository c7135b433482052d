"""Evaluation of a model on a dataset split: metrics to JSON, figures to PNG.

``propanom-evaluate MODEL DATASET --split test --out DIR [--labels truth|relabeled]`` writes
into DIR:

- ``metrics.json``: per-timestep precision/recall/F1 (macro, weighted, micro, per class),
  plain and 'corrected' (metrics.correct_post_failure), the mean cross-entropy, and the
  per-trial first-report summary (first-reported-class accuracy, detection delay); with
  ``--detector FILE`` also 'gated' (metrics.gate_by_detector: a class only where the detector
  finds the sample off-nominal) with its own first-report summary;
  ``operator`` (``operator_gated``): the per-run figures of metrics.operator_scores
  (alarmed, first class right, delay, false alarms per nominal run);
- ``trials.json``: per trial, its id, class, reported class, report time and delay;
- ``confusion.png``, ``confusion_corrected.png``: row-normalized 25 x 25 matrices (Fig. 7);
- ``first_report.png``: per-class first-report accuracy and the detection-delay histogram.

Predictions are kept as class ids only (int16), so a 1500-trial test split never holds its
(M, T, 25) probabilities at once.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from propanom_classify._cli import Parser, run_main, setup_torch
from propanom_classify.metrics import (
    confusion_counts,
    correct_post_failure,
    gate_by_detector,
    normalize_rows,
    operator_scores,
    timestep_scores,
    trial_reports,
)
from propanom_classify.model import Classifier
from propanom_sim.catalog import N_CLASSES
from propanom_sim.data.dataset import LABEL_SETS, SPLITS, Dataset
from propanom_sim.errors import DatasetError, UsageError


def predict_split(
    model: Classifier,
    ds: Dataset,
    indices: np.ndarray,
    labels: np.ndarray,
    *,
    batch_size: int = 32,
    context: str = "window",
    progress: bool = False,
) -> tuple[np.ndarray, float]:
    """Predicted class ids (M, T) int16 for trials ``indices`` and the mean cross-entropy."""
    from tqdm import tqdm

    pred = np.empty((len(indices), ds.n_samples), dtype=np.int16)
    nll, count = 0.0, 0
    for i in tqdm(
        range(0, len(indices), batch_size), desc="predict", disable=not progress, leave=False
    ):
        idx = indices[i : i + batch_size]
        p = model.predict_proba(ds.sensors[idx], batch_size=batch_size, context=context)
        y = np.asarray(labels[idx], dtype=np.int64)
        pred[i : i + len(idx)] = p.argmax(-1)
        py = np.take_along_axis(p, y[..., None], -1)[..., 0]
        nll -= float(np.log(np.maximum(py, 1e-12)).sum())
        count += y.size
    return pred, nll / count


def detector_flags(detector, ds: Dataset, indices: np.ndarray) -> np.ndarray:
    """``(M, T)`` bool: the detector's final ``F_ovr > 1`` on trials ``indices``, 64 at a time."""
    return np.concatenate(
        [detector.anomalous(ds.sensors[indices[i : i + 64]]) for i in range(0, len(indices), 64)]
    )


def evaluate(
    model: Classifier,
    ds: Dataset,
    *,
    split: str = "test",
    labels: str = "truth",
    debounce: int = 3,
    batch_size: int = 32,
    context: str = "window",
    max_trials: int | None = None,
    progress: bool = False,
    detector=None,
    anomalous: np.ndarray | None = None,
) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Metrics dict (JSON-ready) and the arrays behind the figures (confusion counts, delays).

    With a fitted ``detector`` (MDistanceDetector) the 'gated' variant is added; its flags on
    the split (:func:`detector_flags`) may be given as ``anomalous`` when already computed.
    """
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    indices = ds.split[split]
    if max_trials is not None:
        indices = indices[:max_trials]
    if len(indices) == 0:
        raise DatasetError(f"{ds.path}: split {split!r} has no trials")
    lab = ds.labels(labels)
    y_pred, loss = predict_split(
        model, ds, indices, lab, batch_size=batch_size, context=context, progress=progress
    )
    y_true = np.asarray(lab[indices])
    class_ids = ds.class_ids[indices]
    start, end = ds.anomaly_window()
    y_corr = correct_post_failure(y_true, y_pred, class_ids, end[indices], ds.times)
    plain = timestep_scores(y_true, y_pred)
    corrected = timestep_scores(y_true, y_corr)
    reports = trial_reports(y_pred, class_ids, start[indices], ds.times, debounce)
    per_trial = reports.pop("per_trial")
    operator = operator_scores(y_pred, class_ids, start[indices], ds.times).to_dict()
    operator.pop("per_trial")
    result = {
        "model": model.header.get("training", {}),
        "dataset": str(ds.path),
        "fingerprint": ds.fingerprint(labels),
        "split": split,
        "labels": labels,
        "context": context,
        "n_trials": len(indices),
        "cross_entropy": loss,
        "plain": plain,
        "corrected": corrected,
        "corrected_samples": int((y_corr != y_pred).sum()),
        "first_report": reports,
        "operator": operator,
    }
    if detector is not None:
        if anomalous is None:
            anomalous = detector_flags(detector, ds, indices)
        y_gated = gate_by_detector(y_pred, anomalous)
        gated_reports = trial_reports(y_gated, class_ids, start[indices], ds.times, debounce)
        gated_reports.pop("per_trial")
        gated_operator = operator_scores(y_gated, class_ids, start[indices], ds.times).to_dict()
        gated_operator.pop("per_trial")
        result |= {
            "detector": detector.fingerprint,
            "gated": timestep_scores(y_true, y_gated),
            "gated_samples": int((y_gated != y_pred).sum()),
            "first_report_gated": gated_reports,
            "operator_gated": gated_operator,
        }
    trials = [
        {
            "index": int(i),
            "trial_id": ds.trials[i]["trial_id"],
            "class_id": int(class_ids[j]),
            "reported_class": per_trial["reported_class"][j],
            "report_time_s": None
            if per_trial["report_index"][j] < 0
            else float(ds.times[per_trial["report_index"][j]]),
            "delay_s": per_trial["delay_s"][j],
        }
        for j, i in enumerate(indices)
    ]
    arrays = {
        "confusion": confusion_counts(y_true, y_pred),
        "confusion_corrected": confusion_counts(y_true, y_corr),
        "delay_s": np.array([np.nan if d is None else d for d in per_trial["delay_s"]]),
        "trials": trials,  # type: ignore[dict-item]
    }
    return result, arrays


def plot_confusion(counts: np.ndarray, title: str, path: Path) -> None:
    """Fig. 7 style: row-normalized matrix, class ids on both axes, values on cells >= 0.01."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = normalize_rows(counts)
    fig, ax = plt.subplots(figsize=(9, 8))
    im = ax.imshow(m, cmap="Blues", vmin=0, vmax=1)
    ticks = np.arange(N_CLASSES)
    ax.set_xticks(ticks, [str(k) for k in ticks], fontsize=7)
    ax.set_yticks(ticks, [str(k) for k in ticks], fontsize=7)
    ax.set_xlabel("predicted class")
    ax.set_ylabel("true class")
    ax.set_title(title, fontsize=10)
    for r, c in zip(*np.nonzero(m >= 0.01), strict=True):
        ax.text(
            c,
            r,
            f"{m[r, c]:.2f}".lstrip("0"),
            ha="center",
            va="center",
            fontsize=5,
            color="white" if m[r, c] > 0.5 else "black",
        )
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="fraction of true-class samples")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_first_report(reports: dict[str, Any], delay_s: np.ndarray, path: Path) -> None:
    """Per-class first-report accuracy (bars) and detection-delay histogram."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4))
    pc = reports["per_class"]
    a.bar([p["class_id"] for p in pc], [p["first_class_accuracy"] for p in pc], color="tab:blue")
    a.set_xticks(range(1, N_CLASSES))
    a.set_ylim(0, 1)
    a.set_xlabel("true class")
    a.set_ylabel("first reported class correct")
    a.set_title(f"first-report accuracy (debounce {reports['debounce']} samples)")
    d = delay_s[np.isfinite(delay_s)]
    if d.size:
        b.hist(d, bins=40, color="tab:orange")
    b.set_xlabel("first report - anomaly start [s]")
    b.set_ylabel("trials")
    b.set_title("detection delay")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_outputs(out: Path, result: dict[str, Any], arrays: dict[str, Any]) -> None:
    """metrics.json, trials.json and the three PNGs into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(result, indent=1))
    (out / "trials.json").write_text(json.dumps(arrays["trials"], indent=1))
    for key, name in (("confusion", "plain"), ("confusion_corrected", "corrected")):
        s = result[name]["macro"]
        title = (
            f"{result['split']} split, {result['labels']} labels, {name}: "
            f"macro P {s['precision']:.3f}  R {s['recall']:.3f}  F1 {s['f1']:.3f}"
        )
        plot_confusion(arrays[key], title, out / f"{key}.png")
    plot_first_report(result["first_report"], arrays["delay_s"], out / "first_report.png")


def build_parser() -> Parser:
    p = Parser(prog="propanom-evaluate", description="Evaluate a model on a dataset split.")
    p.add_argument("model", help="model file from propanom-train")
    p.add_argument("dataset", help="dataset directory")
    p.add_argument("--split", choices=SPLITS, default="test")
    p.add_argument("--out", required=True, help="directory for metrics.json and figures")
    p.add_argument("--labels", choices=LABEL_SETS, default="truth")
    p.add_argument("--debounce", type=int, default=3, help="samples for a first report (>= 1)")
    p.add_argument("--detector", default=None, help="detector file: add the detector-gated variant")
    p.add_argument(
        "--context",
        choices=("window", "live"),
        default="window",
        help="window: the training scheme; live: exactly what the node computes",
    )
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--max-trials", type=int, default=None)
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--threads", type=int, default=None)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point ``propanom-evaluate``."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --help, or bad input already reported in one line
        return int(e.code or 0)

    def body() -> int:
        from propanom_classify.modelfile import load_model

        if args.debounce < 1:
            raise UsageError(f"--debounce must be >= 1, got {args.debounce}")
        device = setup_torch(args.device, args.threads)
        model = load_model(args.model, device=device)
        ds = Dataset.open(args.dataset)
        detector = None
        if args.detector is not None:
            from propanom_detect import MDistanceDetector

            detector = MDistanceDetector.load(args.detector)
        result, arrays = evaluate(
            model,
            ds,
            split=args.split,
            labels=args.labels,
            debounce=args.debounce,
            batch_size=args.batch_size,
            context=args.context,
            max_trials=args.max_trials,
            progress=sys.stderr.isatty(),
            detector=detector,
        )
        result["model_file"] = str(Path(args.model).resolve())
        write_outputs(Path(args.out), result, arrays)
        p, c = result["plain"]["macro"], result["corrected"]["macro"]
        line = (
            f"{args.split}: macro P/R/F1 {p['precision']:.3f}/{p['recall']:.3f}/{p['f1']:.3f}  "
            f"corrected {c['precision']:.3f}/{c['recall']:.3f}/{c['f1']:.3f}"
        )
        if "gated" in result:
            g = result["gated"]["macro"]
            line += f"  gated {g['precision']:.3f}/{g['recall']:.3f}/{g['f1']:.3f}"
        print(f"{line}  -> {args.out}")
        return 0

    return run_main("propanom-evaluate", body)


if __name__ == "__main__":
    sys.exit(main())
