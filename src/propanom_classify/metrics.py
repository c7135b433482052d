"""Per-timestep classification metrics, the post-failure correction, detector gating,
per-trial reports, and the operator's per-run figures.

All precision/recall/F1 numbers come from ``sklearn.metrics.precision_recall_fscore_support``
over ALL 25 classes (``labels=range(25)``, ``zero_division=0``): a class absent from a split
counts as zero in the macro average instead of being dropped, so a model that never names a
class is not rewarded for a split that happens to lack it. (``macro_present`` keeps the old
average over the classes present in labels or predictions, for comparison.) The per-class
table lists all 25 classes with their support.

:func:`operator_scores` is what an operator reads off a run: was there an alarm, was the first
reported class right, how late, and how often nominal runs alarm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from sklearn.metrics import confusion_matrix, precision_recall_fscore_support

from propanom_sim.catalog import CLASSES, N_CLASSES, NOMINAL, confusable_set


def timestep_scores(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, Any]:
    """Precision, recall, F1 (macro, weighted, micro) and per-class values over all samples.

    Averages are over all 25 classes (absent ones count as zero); ``macro_present`` is the
    macro average over the classes present in labels or predictions (scikit-learn's default).
    """
    t = np.asarray(y_true).ravel()
    p = np.asarray(y_pred).ravel()
    if t.shape != p.shape:
        raise ValueError(f"y_true and y_pred differ in size: {t.shape} vs {p.shape}")
    out: dict[str, Any] = {"n_samples": int(t.size)}
    every = np.arange(N_CLASSES)
    for key, avg, labels in (
        ("macro", "macro", every),
        ("weighted", "weighted", every),
        ("micro", "micro", every),
        ("macro_present", "macro", None),
    ):
        pr, rc, f1, _ = precision_recall_fscore_support(
            t, p, labels=labels, average=avg, zero_division=0
        )
        out[key] = {"precision": float(pr), "recall": float(rc), "f1": float(f1)}
    pr, rc, f1, sup = precision_recall_fscore_support(
        t, p, labels=np.arange(N_CLASSES), average=None, zero_division=0
    )
    out["per_class"] = [
        {
            "class_id": k,
            "name": CLASSES[k],
            "precision": float(pr[k]),
            "recall": float(rc[k]),
            "f1": float(f1[k]),
            "support": int(sup[k]),
        }
        for k in range(N_CLASSES)
    ]
    return out


def correct_post_failure(
    y_true: np.ndarray,
    y_pred: np.ndarray,
    class_ids: np.ndarray,
    anomaly_end: np.ndarray,
    times: np.ndarray,
) -> np.ndarray:
    """The paper's 'corrected' predictions (III.A, Fig. 6): forgive confusable classes post-failure.

    For trial m of class c, a predicted sample at time t counts as correct (the prediction is
    replaced by the label) exactly when all of:

    - ``t > anomaly_end[m]`` (the injected failure has ended; NaN = nominal, never corrected);
    - ``y_true[m, t] == c`` (the label says the trial's anomaly is still visible: with
      relabeled labels, a detector-extended residual; where the label is nominal, no
      correction, so a false alarm stays a false alarm);
    - ``y_pred[m, t]`` is in ``confusable_set(c)`` (same component, post-failure look-alike).

    Only which-class confusions are forgiven, never anomalous-vs-nominal errors. With truth
    labels the label after the failure end is nominal, so the correction changes nothing
    there. Inputs: y (M, T), class_ids (M,), anomaly_end (M,) [s], times (T,) [s].
    """
    y_true = np.asarray(y_true)
    y_pred = np.asarray(y_pred)
    class_ids = np.asarray(class_ids)
    end = np.asarray(anomaly_end, dtype=np.float64)
    if y_true.shape != y_pred.shape or y_true.ndim != 2:
        raise ValueError(
            f"y_true and y_pred must both be (M, T), got {y_true.shape}, {y_pred.shape}"
        )
    m, t = y_true.shape
    if class_ids.shape != (m,) or end.shape != (m,) or np.shape(times) != (t,):
        raise ValueError("class_ids and anomaly_end must be (M,), times (T,)")
    accept = np.zeros((N_CLASSES, N_CLASSES), dtype=bool)  # accept[c, k]: k forgiven for c
    for c in range(N_CLASSES):
        accept[c, sorted(confusable_set(c))] = True
    with np.errstate(invalid="ignore"):
        after = np.asarray(times)[None, :] > end[:, None]  # NaN end -> False
    fix = after & (y_true == class_ids[:, None]) & accept[class_ids[:, None], y_pred]
    return np.where(fix, y_true, y_pred)


def gate_by_detector(y_pred: np.ndarray, anomalous: np.ndarray) -> np.ndarray:
    """Predictions kept where the detector finds the sample off-nominal, nominal elsewhere.

    The classifier names the failure; the detector, fitted to nominal runs only, says whether
    there is one. Requiring both trades recall (anomalies inside the nominal family are not
    reported) for far fewer false alarms. ``anomalous (M, T)`` is the detector's final
    ``F_ovr > 1``, which a live graph knows only once the forward windows of a sample are
    complete (up to the longest window's span, 100 samples = 46 s, after it).
    """
    y_pred = np.asarray(y_pred)
    anomalous = np.asarray(anomalous, dtype=bool)
    if anomalous.shape != y_pred.shape:
        raise ValueError(
            f"anomalous must have the shape of y_pred {y_pred.shape}, got {anomalous.shape}"
        )
    return np.where(anomalous, y_pred, NOMINAL).astype(y_pred.dtype)


def confusion_counts(y_true: np.ndarray, y_pred: np.ndarray) -> np.ndarray:
    """(25, 25) counts, rows = true class, columns = predicted class."""
    return confusion_matrix(
        np.asarray(y_true).ravel(), np.asarray(y_pred).ravel(), labels=np.arange(N_CLASSES)
    )


def normalize_rows(counts: np.ndarray) -> np.ndarray:
    """Row-normalized confusion matrix (a class with no samples gives a zero row)."""
    counts = np.asarray(counts, dtype=np.float64)
    total = counts.sum(1, keepdims=True)
    return np.divide(counts, total, out=np.zeros_like(counts), where=total > 0)


def first_reports(y_pred: np.ndarray, debounce: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Per trial, the first reported anomaly: (class id or -1, sample index of the report or -1).

    A report is issued at sample t when the last ``debounce`` predictions (t - k + 1 .. t) are
    all the same non-nominal class; ``debounce=1`` is the first non-nominal prediction. The
    index is when the report is issued (what an operator sees live), not when the run began.
    """
    y = np.asarray(y_pred)
    k = int(debounce)
    if k < 1:
        raise ValueError(f"debounce must be >= 1, got {debounce}")
    m, t = y.shape
    cls = np.full(m, -1, dtype=np.int64)
    at = np.full(m, -1, dtype=np.int64)
    if t < k:
        return cls, at
    w = sliding_window_view(y, k, axis=1)  # (M, T-k+1, k)
    hit = (w != NOMINAL).all(-1) & (w == w[..., :1]).all(-1)
    any_hit = hit.any(1)
    first = hit.argmax(1)
    rows = np.flatnonzero(any_hit)
    at[rows] = first[rows] + k - 1
    cls[rows] = y[rows, at[rows]]
    return cls, at


def trial_reports(
    y_pred: np.ndarray,
    class_ids: np.ndarray,
    anomaly_start: np.ndarray,
    times: np.ndarray,
    debounce: int = 1,
) -> dict[str, Any]:
    """First-reported-class accuracy and detection delay over trials.

    Anomaly trials: accuracy = first reported class == trial class (also within the confusable
    set); delay = time of the first report - anomaly start [s] (negative: a report before the
    injection, i.e. a false alarm that happened to come first); undetected trials have no delay.
    Nominal trials: false-alarm rate = fraction with any report.
    """
    class_ids = np.asarray(class_ids)
    start = np.asarray(anomaly_start, dtype=np.float64)
    times = np.asarray(times)
    cls, at = first_reports(y_pred, debounce)
    anomalous = class_ids != NOMINAL
    detected = at >= 0
    delay = np.where(detected & anomalous, times[np.maximum(at, 0)] - start, np.nan)
    exact = anomalous & (cls == class_ids)
    confusable = np.array(
        [
            a and c in confusable_set(int(k))
            for a, c, k in zip(anomalous, cls, class_ids, strict=True)
        ],
        dtype=bool,
    )
    n_anom = int(anomalous.sum())
    n_nom = int((~anomalous).sum())
    d = delay[np.isfinite(delay)]
    per_class = []
    for k in range(1, N_CLASSES):
        sel = class_ids == k
        if sel.any():
            dk = delay[sel][np.isfinite(delay[sel])]
            per_class.append(
                {
                    "class_id": k,
                    "name": CLASSES[k],
                    "n_trials": int(sel.sum()),
                    "first_class_accuracy": float(exact[sel].mean()),
                    "detected": float(detected[sel].mean()),
                    "median_delay_s": float(np.median(dk)) if dk.size else None,
                }
            )
    return {
        "debounce": int(debounce),
        "n_anomaly_trials": n_anom,
        "n_nominal_trials": n_nom,
        "first_class_accuracy": float(exact.sum() / n_anom) if n_anom else None,
        "first_class_accuracy_confusable": float(confusable.sum() / n_anom) if n_anom else None,
        "detected_fraction": float(detected[anomalous].mean()) if n_anom else None,
        "delay_s": {
            "mean": float(d.mean()) if d.size else None,
            "median": float(np.median(d)) if d.size else None,
            "p90": float(np.percentile(d, 90)) if d.size else None,
        },
        "false_alarm_rate_nominal": float(detected[~anomalous].mean()) if n_nom else None,
        "per_class": per_class,
        "per_trial": {
            "reported_class": cls.tolist(),
            "report_index": at.tolist(),
            "delay_s": [None if not np.isfinite(x) else float(x) for x in delay],
        },
    }


#: Operator states beside 0 nominal and 1..24 a class (OperatorState.msg): an anomaly of
#: unknown class, a transducer failing its validation checks, and a valve instrument (a limit
#: switch the pressures contradict, or the valve telemetry lost); alarms without a class.
UNKNOWN = -1
SENSOR_FAULT = -2
INSTRUMENT_FAULT = -3


def _share(hits: np.ndarray, of: np.ndarray) -> float | None:
    n = int(of.sum())
    return float((hits & of).sum() / n) if n else None


def _delay_stats(d: np.ndarray) -> dict[str, float | None]:
    d = d[np.isfinite(d)]
    return {
        "median": float(np.median(d)) if d.size else None,
        "p90": float(np.percentile(d, 90)) if d.size else None,
    }


@dataclass
class OperatorScores:
    """What :func:`operator_scores` returns: overall, per-class (1..24) and nominal figures.

    Shares of anomalous trials: ``alarmed``, ``first_class_right`` (exact) and
    ``first_class_confusable`` (within ``confusable(c)``), the last two also ``*_of_alarmed``
    (over the alarmed trials only). Delays [s]: first alarm - anomaly start, ``median`` and
    ``p90`` over the alarmed anomalous trials; ``n_early``: those with a negative delay (an
    alarm before the fault began: it still counts as the report, its class is judged). Nominal
    trials: ``false_alarm_rate`` = share alarmed (per run).
    """

    overall: dict[str, Any]
    per_class: list[dict[str, Any]]
    nominal: dict[str, Any]
    per_trial: dict[str, list[Any]] = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: overall, nominal, per_class and per_trial."""
        return {
            "overall": self.overall,
            "nominal": self.nominal,
            "per_class": self.per_class,
            "per_trial": self.per_trial,
        }

    def to_table(self) -> str:
        """Markdown: one row per anomaly class (names from catalog.CLASSES), then all, nominal."""

        def pct(x: float | None) -> str:
            return "—" if x is None else f"{100 * x:.0f} %"

        def sec(x: float | None) -> str:
            return "—" if x is None else f"{x:.1f}"

        head = (
            "| class | trials | alarmed | first class right | right (confusable) | "
            "right of alarmed | delay median [s] | delay p90 [s] | early |\n"
            "|---|---|---|---|---|---|---|---|---|"
        )
        lines = [head]
        for r in [*self.per_class, {**self.overall, "class_id": None, "name": "all anomalies"}]:
            label = r["name"] if r["class_id"] is None else f"{r['class_id']} {r['name']}"
            lines.append(
                f"| {label} | {r['n_trials']} | {pct(r['alarmed'])} | "
                f"{pct(r['first_class_right'])} | {pct(r['first_class_confusable'])} | "
                f"{pct(r['first_class_right_of_alarmed'])} | {sec(r['delay_s']['median'])} | "
                f"{sec(r['delay_s']['p90'])} | {r['n_early']} |"
            )
        n = self.nominal
        lines.append(
            f"| 0 {CLASSES[NOMINAL]} (false alarms per run) | {n['n_trials']} | "
            f"{pct(n['false_alarm_rate'])} | | | | | | |"
        )
        return "\n".join(lines)


def operator_scores(
    states: np.ndarray,
    class_ids: np.ndarray,
    anomaly_start_s: np.ndarray,
    times: np.ndarray,
    confusable: Any = confusable_set,
) -> OperatorScores:
    """Per-run figures an operator reads, from per-sample reported states.

    ``states (M, T)`` int: 0 nominal, 1..24 a reported class, -1 an anomaly of unknown class,
    -2 a sensor fault, -3 an instrument fault (alarms, but no class). Per trial: alarmed (any
    state != 0); the first reported class (the first state in 1..24; -1 to -3 are skipped for
    the class, so a
    trial with only those is alarmed without a class and never right); exact-right and right within
    ``confusable(class_id)``; delay [s] = time of the first state != 0 - anomaly start (a
    negative delay is an early report: counted, and its class judged all the same).
    ``class_ids (M,)``, ``anomaly_start_s (M,)`` (NaN for nominal), ``times (T,)`` [s].
    """
    s = np.asarray(states)
    if s.ndim != 2:
        raise ValueError(f"states must be (M, T), got {s.shape}")
    if not np.issubdtype(s.dtype, np.integer):
        raise ValueError(f"states must be integers, got {s.dtype}")
    if s.size and (s.min() < INSTRUMENT_FAULT or s.max() >= N_CLASSES):
        raise ValueError(
            f"states must be in {INSTRUMENT_FAULT}..{N_CLASSES - 1}, got {s.min()}..{s.max()}"
        )
    m, t = s.shape
    class_ids = np.asarray(class_ids).astype(np.int64)
    start = np.asarray(anomaly_start_s, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    if class_ids.shape != (m,) or start.shape != (m,) or times.shape != (t,):
        raise ValueError("class_ids and anomaly_start_s must be (M,), times (T,)")
    alarm = s != NOMINAL
    alarmed = alarm.any(1)
    first_alarm = np.where(alarmed, alarm.argmax(1), -1)
    named = s > NOMINAL
    has_class = named.any(1)
    first_named = np.where(has_class, named.argmax(1), -1)
    reported = np.where(has_class, s[np.arange(m), np.maximum(first_named, 0)], UNKNOWN)
    anomalous = class_ids != NOMINAL
    exact = anomalous & has_class & (reported == class_ids)
    conf = np.array(
        [
            bool(a and h and int(r) in confusable(int(c)))
            for a, h, r, c in zip(anomalous, has_class, reported, class_ids, strict=True)
        ],
        dtype=bool,
    )
    with np.errstate(invalid="ignore"):
        delay = np.where(anomalous & alarmed, times[np.maximum(first_alarm, 0)] - start, np.nan)
        early = np.isfinite(delay) & (delay < 0)

    def figures(sel: np.ndarray) -> dict[str, Any]:
        al = sel & alarmed
        return {
            "n_trials": int(sel.sum()),
            "n_alarmed": int(al.sum()),
            "alarmed": _share(alarmed, sel),
            "first_class_right": _share(exact, sel),
            "first_class_confusable": _share(conf, sel),
            "first_class_right_of_alarmed": _share(exact, al),
            "first_class_confusable_of_alarmed": _share(conf, al),
            "n_unknown_only": int((al & ~has_class).sum()),
            "delay_s": _delay_stats(delay[sel]),
            "n_early": int((early & sel).sum()),
        }

    per_class = [
        {"class_id": k, "name": CLASSES[k], **figures(class_ids == k)} for k in range(1, N_CLASSES)
    ]
    nominal = ~anomalous
    return OperatorScores(
        overall=figures(anomalous),
        per_class=per_class,
        nominal={
            "n_trials": int(nominal.sum()),
            "n_alarmed": int((nominal & alarmed).sum()),
            "false_alarm_rate": _share(alarmed, nominal),
        },
        per_trial={
            "alarmed": alarmed.tolist(),
            "first_alarm_index": first_alarm.tolist(),
            "reported_class": reported.tolist(),
            "right": exact.tolist(),
            "right_confusable": conf.tolist(),
            "delay_s": [None if not np.isfinite(x) else float(x) for x in delay],
        },
    )
