"""Relabeling the classifier's training labels with the detector (design.md, "Detector").

Inside an anomalous trial, a sample gets the trial's class where the detector finds it
anomalous at or after the anomaly's start (this extends labels over lasting residuals), and
nominal elsewhere; nominal trials stay nominal. Array in, array out, vectorized over trials.

Paired (counterfactual) relabeling, :func:`relabel_paired` (design.md, "What the operator
sees"): the twin gives every anomalous trial a counterfactual, the same seed simulated without
its fault (``propanom_sim.twin.settings.nominal_settings(seed)``). A sample is labeled with the
class where the detector flags the trial and not its counterfactual, at or after the anomaly's
start, in a run of such samples connected to the injected window. Flags the counterfactual shares
are the seed's own nominal outliers, not the fault's.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from propanom_sim.batch.parallel import TaskPool, preload
from propanom_sim.catalog import CLASSES, NOMINAL, SAMPLE_PERIOD
from propanom_sim.data.dataset import Dataset

if TYPE_CHECKING:
    from propanom_detect.detector import MDistanceDetector

preload(__name__)  # relabel_chunk runs as a task


def relabel(
    class_id: np.ndarray,
    anomalous: np.ndarray,
    anomaly_start_index: np.ndarray,
    nominal: int = NOMINAL,
) -> np.ndarray:
    """Detector-corrected per-sample labels.

    Parameters
    ----------
    class_id
        ``(M,)`` class of each trial.
    anomalous
        ``(M, n)`` bool, the detector's ``F_ovr > 1``.
    anomaly_start_index
        ``(M,)`` first sample of the injected anomaly (ignored for nominal trials; may be
        ``n`` or more for an anomaly that starts after the run).
    nominal
        The nominal class id.

    Returns
    -------
    ``(M, n)`` int16: ``class_id`` where anomalous at or after the start, ``nominal`` elsewhere.
    """
    class_id = np.asarray(class_id)
    anomalous = np.asarray(anomalous, dtype=bool)
    start = np.asarray(anomaly_start_index)
    if anomalous.ndim != 2 or class_id.shape != (anomalous.shape[0],):
        raise ValueError(
            f"need class_id (M,) and anomalous (M, n); got {class_id.shape}, {anomalous.shape}"
        )
    if start.shape != class_id.shape:
        raise ValueError(f"anomaly_start_index shape {start.shape} != class_id {class_id.shape}")
    is_anom = class_id != nominal
    if np.any(is_anom & (start < 0)):
        raise ValueError("anomalous trials need anomaly_start_index >= 0")
    t = np.arange(anomalous.shape[1])
    keep = anomalous & (t[None, :] >= start[:, None]) & is_anom[:, None]
    return np.where(keep, class_id[:, None], nominal).astype(np.int16)


def relabel_paired(
    class_id: np.ndarray,
    anomalous: np.ndarray,
    anomalous_counterfactual: np.ndarray,
    start_index: np.ndarray,
    end_index: np.ndarray,
    nominal: int = NOMINAL,
) -> np.ndarray:
    """Per-sample labels from the detector's flags on each trial and on its fault-free twin.

    Parameters
    ----------
    class_id
        ``(M,)`` class of each trial.
    anomalous, anomalous_counterfactual
        ``(M, n)`` bool: the detector's flags on the trial and on the same seed without its
        fault (ignored for nominal trials).
    start_index, end_index
        ``(M,)`` first and last sample of the injected window (inclusive; ``end_index >= n``
        means to the end of the run; a start of ``n`` or more: the fault never shows).
        Ignored for nominal trials.
    nominal
        The nominal class id.

    Returns
    -------
    ``(M, n)`` int16: in an anomalous trial, the candidates are the samples at or after the
    start flagged on the trial and not on the counterfactual; a maximal run of candidates is
    labeled with the class if it overlaps ``[start, end]`` (an extension connected to the
    injected window), and everything else is nominal. Nominal trials stay nominal.
    """
    class_id = np.asarray(class_id)
    anomalous = np.asarray(anomalous, dtype=bool)
    counter = np.asarray(anomalous_counterfactual, dtype=bool)
    start = np.asarray(start_index)
    end = np.asarray(end_index)
    if anomalous.ndim != 2 or class_id.shape != (anomalous.shape[0],):
        raise ValueError(
            f"need class_id (M,) and anomalous (M, n); got {class_id.shape}, {anomalous.shape}"
        )
    if counter.shape != anomalous.shape:
        raise ValueError(
            f"anomalous_counterfactual shape {counter.shape} != anomalous {anomalous.shape}"
        )
    for name, a in (("start_index", start), ("end_index", end)):
        if a.shape != class_id.shape:
            raise ValueError(f"{name} shape {a.shape} != class_id {class_id.shape}")
    is_anom = class_id != nominal
    if np.any(is_anom & (start < 0)):
        raise ValueError("anomalous trials need start_index >= 0")
    bad = is_anom & (end < start)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"trial {i}: end_index {int(end[i])} < start_index {int(start[i])} "
            f"({int(bad.sum())} such trial(s))"
        )
    m, n = anomalous.shape
    t = np.arange(n)[None, :]
    cand = anomalous & ~counter & (t >= start[:, None]) & is_anom[:, None]
    # Number the maximal runs of candidates over the whole array (a run never crosses rows:
    # every row's first candidate starts a run), then keep the runs with a sample in the
    # injected window.
    begins = cand.copy()
    begins[:, 1:] &= ~cand[:, :-1]
    run_id = np.cumsum(begins, axis=None).reshape(m, n)
    in_window = cand & (t <= end[:, None])
    keep_run = np.zeros(int(run_id[-1, -1]) + 1 if run_id.size else 1, dtype=bool)
    keep_run[run_id[in_window]] = True
    keep = cand & keep_run[run_id]
    return np.where(keep, class_id[:, None], nominal).astype(np.int16)


@dataclass
class ClassRelabelStats:
    """How relabeling changed one class's labels.

    ``unseen_share``: share of the injected samples the detector did not see (relabeled
    nominal). ``extended_samples`` / ``extended_seconds``: labeled samples outside the
    injected window, total over the class and mean per trial. ``undetected_trials``: share of
    the class's trials with no sample labeled at all. ``nominal_outlier_samples`` (only when
    the report is given the paper rule's labels beside paired ones): samples the paper rule
    labels and the paired rule does not, i.e. flags the counterfactual shares or that are not
    connected to the injected window; total over the class.
    """

    class_id: int
    name: str
    n_trials: int
    injected_samples: int
    unseen_share: float
    extended_samples: int
    extended_samples_per_trial: float
    extended_seconds_per_trial: float
    undetected_trials: float
    nominal_outlier_samples: int | None = None


@dataclass
class RelabelReport:
    """Per-class relabeling statistics (anomaly classes present in the data)."""

    rows: list[ClassRelabelStats]
    dt: float | None

    def as_dicts(self) -> list[dict]:
        return [asdict(r) for r in self.rows]

    def to_table(self) -> str:
        """A markdown table of the rows."""
        head = (
            "| id | class | trials | injected | unseen | extended | ext/trial | ext s/trial "
            "| undetected trials |\n|---|---|---|---|---|---|---|---|---|"
        )
        outliers = any(r.nominal_outlier_samples is not None for r in self.rows)
        if outliers:
            head = head.replace(" |\n|", " | nominal outliers |\n|") + "---|"
        lines = [head]
        for r in self.rows:
            line = (
                f"| {r.class_id} | {r.name} | {r.n_trials} | {r.injected_samples} | "
                f"{r.unseen_share:.1%} | {r.extended_samples} | "
                f"{r.extended_samples_per_trial:.1f} | {r.extended_seconds_per_trial:.2f} | "
                f"{r.undetected_trials:.1%} |"
            )
            if outliers:
                line += f" {r.nominal_outlier_samples} |"
            lines.append(line)
        return "\n".join(lines)


def relabel_report(
    truth: np.ndarray,
    relabeled: np.ndarray,
    class_id: np.ndarray,
    dt: float | None = SAMPLE_PERIOD,
    nominal: int = NOMINAL,
    paper_labels: np.ndarray | None = None,
) -> RelabelReport:
    """Compare injected labels ``truth (M, n)`` with ``relabeled (M, n)``, per class.

    The injected window of a trial is where ``truth`` is not nominal. ``dt`` (seconds per
    sample, by default the twin's sample period) converts extensions to seconds (NaN if None).
    ``paper_labels (M, n)``: the paper rule's labels (:func:`relabel`) when ``relabeled`` is
    paired (:func:`relabel_paired`); fills ``nominal_outlier_samples``.
    """
    truth = np.asarray(truth)
    relabeled = np.asarray(relabeled)
    class_id = np.asarray(class_id)
    injected = truth != nominal
    labeled = relabeled != nominal
    outlier = None
    if paper_labels is not None:
        paper_labels = np.asarray(paper_labels)
        if paper_labels.shape != relabeled.shape:
            raise ValueError(
                f"paper_labels shape {paper_labels.shape} != relabeled {relabeled.shape}"
            )
        outlier = (paper_labels != nominal) & ~labeled
    rows = []
    for c in np.unique(class_id[class_id != nominal]):
        sel = class_id == c
        inj = injected[sel]
        lab = labeled[sel]
        n_inj = int(inj.sum())
        unseen = float((inj & ~lab).sum() / n_inj) if n_inj else float("nan")
        ext = int((lab & ~inj).sum())
        n_tr = int(sel.sum())
        per_trial = ext / n_tr
        rows.append(
            ClassRelabelStats(
                class_id=int(c),
                name=CLASSES[int(c)] if 0 <= int(c) < len(CLASSES) else str(int(c)),
                n_trials=n_tr,
                injected_samples=n_inj,
                unseen_share=unseen,
                extended_samples=ext,
                extended_samples_per_trial=per_trial,
                extended_seconds_per_trial=per_trial * dt if dt is not None else float("nan"),
                undetected_trials=float((~lab.any(axis=1)).mean()),
                nominal_outlier_samples=None if outlier is None else int(outlier[sel].sum()),
            )
        )
    return RelabelReport(rows, dt)


def relabel_chunk(
    detector: MDistanceDetector,
    sensors: np.ndarray,
    class_id: np.ndarray,
    anomaly_start_index: np.ndarray,
) -> np.ndarray:
    """Relabeled labels ``(M, n)`` of a chunk of anomalous trials: one task of a relabel run."""
    anom = detector.anomalous(np.asarray(sensors), chunk_size=64)
    return relabel(class_id, anom, anomaly_start_index)


def detect_and_relabel(
    detector,
    sensors: np.ndarray,
    class_id: np.ndarray,
    anomaly_start_index: np.ndarray,
    chunk_size: int = 256,
    progress: Callable[[int], object] | None = None,
    pool: TaskPool | None = None,
) -> np.ndarray:
    """Relabel trials straight from sensor data ``(M, n, P)``, chunk by chunk.

    Only the anomalous trials are scored (nominal trials stay nominal whatever the detector
    says). ``sensors`` may be a memmap: it is read one chunk at a time, as chunks are handed
    to ``pool`` (default: this process). Each trial's labels depend on that trial alone, so
    they are the same bytes for any pool and chunk size.
    """
    pool = TaskPool() if pool is None else pool
    class_id = np.asarray(class_id)
    start = np.asarray(anomaly_start_index)
    n_trials, n = sensors.shape[0], sensors.shape[1]
    labels = np.full((n_trials, n), NOMINAL, dtype=np.int16)
    idx = np.flatnonzero(class_id != NOMINAL)
    if progress is not None and len(idx) < n_trials:
        progress(n_trials - len(idx))
    chunks = {
        f"relabel chunk {k}": idx[lo : lo + chunk_size]
        for k, lo in enumerate(range(0, len(idx), chunk_size))
    }
    with pool:
        shared = pool.share(detector)
        tasks = (
            (key, (shared, sensors[sel], class_id[sel], start[sel])) for key, sel in chunks.items()
        )
        for key, chunk_labels in pool.map(relabel_chunk, tasks):
            sel = chunks[key]
            labels[sel] = chunk_labels
            if progress is not None:
                progress(len(sel))
    return labels


def relabel_dataset(
    dataset_path: Path,
    detector: MDistanceDetector,
    progress: bool = True,
    pool: TaskPool | None = None,
):
    """Relabel a dataset in place; returns the report and the seconds it took.

    The trials are scored on ``pool`` (default: this process).
    """
    ds = Dataset.open(dataset_path)
    start_s, _end_s = ds.anomaly_window()
    times = np.asarray(ds.times)
    start_index = np.where(
        np.isfinite(start_s), np.searchsorted(times, np.nan_to_num(start_s, nan=0.0)), 0
    )
    class_id = ds.class_ids
    t0 = time.perf_counter()
    from tqdm import tqdm

    with tqdm(total=ds.n_trials, desc="relabel", unit="trial", disable=not progress) as bar:
        labels = detect_and_relabel(
            detector, ds.sensors, class_id, start_index, progress=bar.update, pool=pool
        )
    seconds = time.perf_counter() - t0
    ds.set_labels("relabeled", labels)
    dt = float(times[1] - times[0]) if len(times) > 1 else None
    return relabel_report(ds.labels("truth"), labels, class_id, dt=dt), seconds
