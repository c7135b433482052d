"""Detectability study (paper Fig. 4, lesson 1): which simulated anomalies the detector sees.

* :func:`leak_sweep`: internal leaks (classes 3, 8, 13) on a grid of log10(leak area fraction)
  x start time, a few seeds per cell; :func:`min_detectable` the smallest fraction that is
  detected in at least ``level`` of the seeds at every larger fraction (log10-interpolated).
* :func:`detectable_lower_table`: that curve plus a margin as the step table the generator's
  "detectable" leak bounds use (``propanom_sim.twin.settings.DETECTABLE_LEAK_LOG10_LOWER``).
* :func:`score_generated`: per class, the share of generated trials the detector finds in
  their window and the mean share of injected samples flagged.

A trial is *detected* when at least ``min_flagged`` samples are anomalous (``F_ovr > 1``) in
``[anomaly_start, anomaly_end + settle_s]``. The same test on the nominal run of the same seed
(same dispersions and sensor noise, no fault) gives the null rate, reported beside.
CLI: ``propanom-detectability {fit,sweep,table,score}``; see docs/detectability.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from propanom_detect.detector import MDistanceDetector
from propanom_detect.nominal import simulate_sensors, twin_nominal_sensors
from propanom_detect.studies.false_alarm import nominal_false_alarms
from propanom_sim import cli

#: Leak classes and their component (catalog ids 3, 8, 13).
LEAK_CLASSES = (3, 8, 13)
#: Seconds after ``anomaly_end`` still counted as the leak's: the longest default window's
#: span (95 samples = 43.7 s) rounded up. The forward-backward minimum can place the end of
#: a step change up to one span late, and the residual a leak leaves is still the leak's.
SETTLE_S = 45.0
#: Flagged samples needed inside the window (a lone false alarm does not count); a shorter
#: fault needs as many as it has injected samples.
MIN_FLAGGED = 5
#: Detection share that makes a leak fraction "detectable".
LEVEL = 0.9
#: Default seeds (disjoint ranges; the generator's seeds are 63-bit hashes).
FIT_SEED0 = 300_000
SWEEP_SEED0 = 400_000
SCORE_SEED0 = 500_000


# ---------------------------------------------------------------------------- simulation
def fit_or_load(
    path: str | Path | None,
    n_nominal: int = 300,
    seed0: int = FIT_SEED0,
    cutoff_folds: int = 5,
    workers: int = 1,
) -> MDistanceDetector:
    """Load the detector at ``path`` if it exists, else fit one and save it there."""
    if path is not None and Path(path).exists():
        return MDistanceDetector.load(path)
    nominal = twin_nominal_sensors(n_nominal, seed0, workers)
    det = MDistanceDetector(cutoff_folds=cutoff_folds).fit(nominal)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        det.save(path)
    return det


# ---------------------------------------------------------------------------- detection
def window_indices(start_s: float, end_s: float, settle_s: float = SETTLE_S) -> tuple[int, int]:
    """Sample index range ``[i0, i1)`` covering ``[start_s, end_s + settle_s]``."""
    from propanom_sim import catalog

    dt = catalog.SAMPLE_PERIOD
    i0 = max(0, math.ceil(start_s / dt - 1e-9))
    i1 = min(catalog.N_SAMPLES, math.floor((end_s + settle_s) / dt + 1e-9) + 1)
    return i0, max(i0, i1)


@dataclass(frozen=True)
class TrialScore:
    """Detector verdicts of trials on their anomaly windows (arrays over trials)."""

    detected: np.ndarray  # bool: >= min_flagged anomalous samples in the window
    flagged: np.ndarray  # int: anomalous samples in the window
    max_fraction: np.ndarray  # max F_ovr in the window
    injected_share: np.ndarray  # share of the injected samples [start, end] flagged
    new_flagged: np.ndarray  # int: flagged where the reference (nominal run) is not
    detected_new: np.ndarray  # bool: >= min_flagged new flags (= detected without reference)


def score_windows(
    overall: np.ndarray,
    starts: Sequence[float],
    ends: Sequence[float],
    settle_s: float = SETTLE_S,
    min_flagged: int = MIN_FLAGGED,
    reference: np.ndarray | None = None,
) -> TrialScore:
    """Score ``overall`` F_ovr ``(M, n)`` on each trial's ``[start, end + settle_s]``.

    ``reference (M, n)``: F_ovr of each trial's nominal counterpart (same seed, no fault);
    then ``detected_new`` counts only samples the fault itself made anomalous. A fault
    shorter than ``min_flagged`` samples (fail open/closed: 2-4 samples) needs as many
    flagged samples as it has injected ones."""
    m = overall.shape[0]
    flagged = np.zeros(m, np.int64)
    new = np.zeros(m, np.int64)
    fmax = np.zeros(m)
    inj = np.zeros(m)
    n_inj = np.zeros(m, np.int64)
    for i in range(m):
        i0, i1 = window_indices(starts[i], ends[i], settle_s)
        j0, j1 = window_indices(starts[i], ends[i], 0.0)
        n_inj[i] = j1 - j0
        seg = overall[i, i0:i1] > 1.0
        flagged[i] = int(np.sum(seg))
        if reference is None:
            new[i] = flagged[i]
        else:
            new[i] = int(np.sum(seg & ~(reference[i, i0:i1] > 1.0)))
        fmax[i] = float(np.nanmax(overall[i, i0:i1])) if i1 > i0 else 0.0
        inj[i] = float(np.mean(overall[i, j0:j1] > 1.0)) if j1 > j0 else 0.0
    need = np.minimum(min_flagged, np.maximum(1, n_inj))
    return TrialScore(flagged >= need, flagged, fmax, inj, new, new >= need)


def _overall(det: MDistanceDetector, x: np.ndarray) -> np.ndarray:
    return det.fractions(x, per_channel=False, forward_backward=False).overall


# ---------------------------------------------------------------------------- leak sweep
@dataclass(frozen=True)
class LeakSweep:
    """Detection of one leak class on a (start time, log10 fraction, seed) grid.

    ``detected``: the leak made at least ``min_flagged`` samples anomalous that are not
    anomalous in the seed's nominal run (the study's criterion); ``detected_raw``: at least
    ``min_flagged`` anomalous samples in the window, whatever the nominal run does."""

    class_id: int
    starts_s: np.ndarray  # (S,)
    log10_fractions: np.ndarray  # (F,) ascending
    seeds: np.ndarray  # (K,)
    detected: np.ndarray  # (S, F, K) bool, paired with the nominal run
    detected_raw: np.ndarray  # (S, F, K) bool
    max_fraction: np.ndarray  # (S, F, K) max F_ovr in the window
    null_detected: np.ndarray  # (S, K) bool: the raw test on the seed's nominal run

    @property
    def share(self) -> np.ndarray:
        """(S, F) detection share over seeds."""
        return self.detected.mean(axis=-1)


def leak_settings(class_id: int, seed: int, start_s: float, log10_fraction: float):
    """Settings of a leak of ``10**log10_fraction`` starting at ``start_s`` (seed's duration,
    shortened to end 1 s before the run ends where needed)."""
    from propanom_sim import catalog, sample_settings

    base = sample_settings(class_id, seed, leak_bounds="table-a1")
    dur = base.anomaly_end_s - base.anomaly_start_s
    end = min(start_s + dur, catalog.DURATION - 1.0)
    return sample_settings(
        class_id,
        seed,
        leak_bounds="table-a1",
        overrides={
            "anomaly_start_s": start_s,
            "anomaly_end_s": end,
            "leak_area_fraction": 10.0**log10_fraction,
        },
    )


def leak_sweep(
    det: MDistanceDetector,
    class_id: int,
    starts_s: Sequence[float],
    log10_fractions: Sequence[float],
    seeds: Sequence[int],
    workers: int = 1,
    settle_s: float = SETTLE_S,
    min_flagged: int = MIN_FLAGGED,
    progress: bool = False,
) -> LeakSweep:
    """Simulate and score every (start, fraction, seed) cell of one leak class."""
    from propanom_sim import sample_settings

    starts = np.asarray(starts_s, float)
    fracs = np.sort(np.asarray(log10_fractions, float))
    seeds_a = np.asarray(seeds, np.int64)
    shape = (starts.size, fracs.size, seeds_a.size)
    detected = np.zeros(shape, bool)
    raw = np.zeros(shape, bool)
    fmax = np.zeros(shape)
    null = np.zeros((starts.size, seeds_a.size), bool)
    nominal = _overall(
        det, simulate_sensors([sample_settings(0, int(k)) for k in seeds_a], workers)
    )
    reference = np.tile(nominal, (fracs.size, 1))  # cell order: fraction-major, seed-minor
    t0 = time.perf_counter()
    for a, t in enumerate(starts):
        cells = [
            leak_settings(class_id, int(k), float(t), float(f)) for f in fracs for k in seeds_a
        ]
        t_on = [c.anomaly_start_s for c in cells]
        t_off = [c.anomaly_end_s for c in cells]
        x = _overall(det, simulate_sensors(cells, workers))
        sc = score_windows(x, t_on, t_off, settle_s, min_flagged, reference)
        detected[a] = sc.detected_new.reshape(fracs.size, seeds_a.size)
        raw[a] = sc.detected.reshape(fracs.size, seeds_a.size)
        fmax[a] = sc.max_fraction.reshape(fracs.size, seeds_a.size)
        k = seeds_a.size
        null[a] = score_windows(nominal, t_on[:k], t_off[:k], settle_s, min_flagged).detected
        if progress:
            print(
                f"  class {class_id} start {t:7.1f} s: share "
                + " ".join(f"{v:.1f}" for v in detected[a].mean(-1))
                + f"  ({time.perf_counter() - t0:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
    return LeakSweep(class_id, starts, fracs, seeds_a, detected, raw, fmax, null)


def min_detectable(share: np.ndarray, log10_fractions: np.ndarray, level: float = LEVEL):
    """Per row of ``share (S, F)``: the smallest log10 fraction from which the share stays
    at or above ``level`` for every larger grid fraction, interpolated linearly in log10
    between the last grid point below ``level`` and the next. ``-inf`` where the smallest
    grid fraction already passes, ``nan`` where the largest does not."""
    share = np.atleast_2d(np.asarray(share, float))
    g = np.asarray(log10_fractions, float)
    out = np.full(share.shape[0], np.nan)
    for a, row in enumerate(share):
        ok = row >= level
        if not ok[-1]:
            continue
        bad = np.flatnonzero(~ok)
        if bad.size == 0:
            out[a] = -np.inf
            continue
        j = bad[-1]  # last failing grid point; j + 1 .. end all pass
        s0, s1 = row[j], row[j + 1]
        out[a] = g[j] + (level - s0) / (s1 - s0) * (g[j + 1] - g[j])
    return out


def detectable_lower_table(
    starts_s: np.ndarray,
    min_log10: np.ndarray,
    log10_grid: np.ndarray,
    margin: float = 0.25,
    t_end: float = 1250.0,
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Step table ``(edges, lower)`` of the generator's raised lower bound.

    Between two grid start times the larger of their minima is used (a detectable leak at
    both ends), rounded up to 0.01; ``-inf`` (detectable at the smallest grid fraction)
    becomes the grid's smallest fraction; ``nan`` (not detectable on the grid) its largest.
    """
    md = np.where(np.isneginf(min_log10), log10_grid[0], min_log10)
    md = np.where(np.isnan(md), log10_grid[-1], md) + margin
    edges = [0.0, *[float(t) for t in starts_s[1:]], t_end]
    pair = [max(md[i], md[min(i + 1, md.size - 1)]) for i in range(md.size)]
    lower = [float(np.ceil(v * 100.0 - 1e-9) / 100.0) for v in pair]  # rounded up to 0.01
    return tuple(edges[: len(lower) + 1]), tuple(lower)


# ---------------------------------------------------------------------------- generated sets
@dataclass(frozen=True)
class ClassScore:
    """Detector verdicts on a generated set of one class."""

    class_id: int
    n: int
    detected_share: float  # >= min_flagged anomalous samples in the window
    detected_new_share: float  # ... of them not anomalous in the seed's nominal run
    injected_flagged_share: float  # mean share of injected samples [start, end] flagged
    null_share: float  # the raw test on the seeds' nominal runs, same windows
    leak_log10: tuple[float, ...] = ()  # per trial, leak classes only
    starts_s: tuple[float, ...] = ()  # per trial
    trial_detected_new: tuple[bool, ...] = ()  # per trial


def generated_settings(class_id: int, n: int, seed0: int, leak_bounds: str) -> list:
    from propanom_sim import sample_settings

    return [sample_settings(class_id, seed0 + i, leak_bounds=leak_bounds) for i in range(n)]


def score_generated(
    det: MDistanceDetector,
    classes: Iterable[int],
    n_per_class: int,
    seed0: int = SCORE_SEED0,
    leak_bounds: str = "detectable",
    workers: int = 1,
    settle_s: float = SETTLE_S,
    min_flagged: int = MIN_FLAGGED,
    nominal: np.ndarray | None = None,
) -> list[ClassScore]:
    """Per class: detected share and mean share of injected samples flagged.

    Class ``c``'s trials use seeds ``seed0 .. seed0 + n - 1`` (so every class, and both leak
    bound versions, share dispersions and noise; ``nominal`` F_ovr of those seeds may be
    passed to skip recomputing the null)."""
    from propanom_sim import sample_settings

    if nominal is None:
        nominal = _overall(
            det,
            simulate_sensors([sample_settings(0, seed0 + i) for i in range(n_per_class)], workers),
        )
    out = []
    for c in classes:
        st = generated_settings(int(c), n_per_class, seed0, leak_bounds)
        starts = [s.anomaly_start_s for s in st]
        ends = [s.anomaly_end_s for s in st]
        x = _overall(det, simulate_sensors(st, workers))
        sc = score_windows(x, starts, ends, settle_s, min_flagged, nominal)
        ns = score_windows(nominal, starts, ends, settle_s, min_flagged)
        leaks = tuple(
            float(np.log10(s.leak_area_fraction))
            for s in st
            if not math.isnan(s.leak_area_fraction)
        )
        out.append(
            ClassScore(
                int(c),
                n_per_class,
                float(sc.detected.mean()),
                float(sc.detected_new.mean()),
                float(sc.injected_share.mean()),
                float(ns.detected.mean()),
                leaks,
                tuple(float(t) for t in starts),
                tuple(bool(v) for v in sc.detected_new),
            )
        )
    return out


# ---------------------------------------------------------------------------- figure
def plot_sweeps(sweeps: Sequence[LeakSweep], path: str | Path, level: float = LEVEL) -> None:
    """Paper Fig. 4 analog: detection share heat map per leak class, the minimum detectable
    fraction, the Table A.1 bounds and the generator's "detectable" lower bound."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from propanom_sim import catalog
    from propanom_sim.twin import settings as st

    fig, axes = plt.subplots(
        1, len(sweeps), figsize=(5.0 * len(sweeps) + 1.0, 4.6), squeeze=False, layout="constrained"
    )
    t_fine = np.linspace(0.0, catalog.DURATION, 1251)
    for ax, sw in zip(axes[0], sweeps, strict=True):
        comp = catalog.class_by_id(sw.class_id).component
        t = sw.starts_s
        g = sw.log10_fractions
        te = np.concatenate(
            [[t[0] - 0.5 * (t[1] - t[0])], 0.5 * (t[1:] + t[:-1]), [t[-1] + 0.5 * (t[-1] - t[-2])]]
        )
        ge = np.concatenate(
            [[g[0] - 0.5 * (g[1] - g[0])], 0.5 * (g[1:] + g[:-1]), [g[-1] + 0.5 * (g[-1] - g[-2])]]
        )
        mesh = ax.pcolormesh(te, ge, sw.share.T, cmap="viridis", vmin=0, vmax=1, shading="flat")
        md = min_detectable(sw.share, g, level)
        ax.plot(
            t,
            np.where(np.isneginf(md), g[0], md),
            "w-o",
            ms=3,
            lw=1.5,
            label=f"min detectable ({level:.0%})",
        )
        a1 = np.array([st.leak_log10_bounds(comp, x) for x in t_fine])
        new = np.array([st.generator_leak_log10_bounds(comp, x, "detectable") for x in t_fine])
        ax.plot(t_fine, a1[:, 0], "r--", lw=1.2, label="Table A.1 bounds")
        ax.plot(t_fine, a1[:, 1], "r--", lw=1.2)
        ax.plot(t_fine, new[:, 0], color="orange", lw=1.5, label="generator bounds (detectable)")
        ax.plot(t_fine, new[:, 1], color="orange", lw=1.5)
        ax.set_xlabel("leak start time (s)")
        ax.set_ylabel("log10 leak area fraction")
        ax.set_title(f"class {sw.class_id}: {catalog.class_by_id(sw.class_id).name}", fontsize=10)
        ax.set_xlim(te[0], te[-1])
        ax.set_ylim(ge[0], ge[-1])
        for x in (1000.0, 1100.0, 1200.0):
            ax.axvline(x, color="k", lw=0.5, alpha=0.4)
        ax.legend(fontsize=7, loc="lower left")
    fig.colorbar(mesh, ax=axes[0].tolist(), label="detection share over seeds")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------- files
def save_sweeps(sweeps: Sequence[LeakSweep], path: str | Path, meta: dict) -> None:
    arrays = {"meta": np.frombuffer(json.dumps(meta).encode(), np.uint8)}
    for sw in sweeps:
        k = f"c{sw.class_id}_"
        arrays |= {
            k + "starts_s": sw.starts_s,
            k + "log10_fractions": sw.log10_fractions,
            k + "seeds": sw.seeds,
            k + "detected": sw.detected,
            k + "detected_raw": sw.detected_raw,
            k + "max_fraction": sw.max_fraction,
            k + "null_detected": sw.null_detected,
        }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)


def load_sweeps(path: str | Path) -> tuple[list[LeakSweep], dict]:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        out = []
        for c in meta["classes"]:
            k = f"c{c}_"
            out.append(
                LeakSweep(
                    int(c),
                    z[k + "starts_s"],
                    z[k + "log10_fractions"],
                    z[k + "seeds"],
                    z[k + "detected"],
                    z[k + "detected_raw"],
                    z[k + "max_fraction"],
                    z[k + "null_detected"],
                )
            )
    return out, meta


# ---------------------------------------------------------------------------- CLI
def _classes(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        try:
            lo, hi = int(a), int(b or a)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"bad class list {text!r} (e.g. 3,8,13 or 1-24)"
            ) from None
        out += range(lo, hi + 1)
    if not out or min(out) < 0 or max(out) > 24:
        raise argparse.ArgumentTypeError(f"classes must be in 0..24, got {text!r}")
    return out


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad number list {text!r}") from None


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return v


def _parser() -> argparse.ArgumentParser:
    p = cli.Parser(prog="propanom-detectability", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True, parser_class=cli.Parser)

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument(
            "--detector", required=True, help="detector file: loaded, or fitted and written"
        )
        q.add_argument("--n-nominal", type=_positive, default=300, help="nominal trials to fit on")
        q.add_argument("--nominal-seed0", type=int, default=FIT_SEED0)
        q.add_argument("--cutoff-folds", type=int, default=5)
        q.add_argument("--workers", type=_positive, default=2)
        q.add_argument("--settle-s", type=float, default=SETTLE_S)
        q.add_argument("--min-flagged", type=_positive, default=MIN_FLAGGED)

    q = sub.add_parser("fit", help="fit the detector on nominal twin runs and save it")
    common(q)
    q = sub.add_parser("sweep", help="leak fraction x start time sweep")
    common(q)
    q.add_argument("--classes", type=_classes, default=list(LEAK_CLASSES))
    q.add_argument(
        "--log10-fractions", type=_floats, default=[round(-5.0 + 0.25 * i, 2) for i in range(15)]
    )
    q.add_argument(
        "--starts",
        type=_floats,
        default=[5.0, *range(50, 1101, 50), 1125.0, 1150.0, 1175.0, 1205.0],
    )
    q.add_argument("--seeds", type=_positive, default=4, help="seeds per cell")
    q.add_argument("--seed0", type=int, default=SWEEP_SEED0)
    q.add_argument("--out", required=True, help="sweep results (.npz)")
    q.add_argument("--figure", default=None, help="figure path (.png)")
    q = sub.add_parser("table", help="print the detectable lower-bound table from a sweep")
    q.add_argument("--sweep", required=True)
    q.add_argument("--margin", type=float, default=0.25, help="decades above the minimum")
    q.add_argument("--level", type=float, default=LEVEL)
    q.add_argument("--figure", default=None, help="redraw the figure with the current settings")
    q = sub.add_parser("false-alarm", help="held-out nominal false alarms, both cutoff modes")
    q.add_argument("--n-fit", type=_positive, default=200)
    q.add_argument("--n-held", type=_positive, default=200)
    q.add_argument("--fit-seed0", type=int, default=100_000)
    q.add_argument("--held-seed0", type=int, default=200_000)
    q.add_argument("--workers", type=_positive, default=2)
    q = sub.add_parser("score", help="detected share per class on generated sets")
    common(q)
    q.add_argument("--classes", type=_classes, default=list(range(1, 25)))
    q.add_argument("--n-per-class", type=_positive, default=30)
    q.add_argument("--seed0", type=int, default=SCORE_SEED0)
    q.add_argument(
        "--leak-bounds", nargs="+", default=["detectable"], choices=["table-a1", "detectable"]
    )
    q.add_argument("--json", default=None, help="write the scores here")
    return p


def _table(args: argparse.Namespace) -> None:
    """``table``: the detectable lower-bound table of a sweep (a ``settings`` literal)."""
    from propanom_sim import catalog

    sweeps, _meta = load_sweeps(args.sweep)
    print(f"# propanom-detectability table --sweep {args.sweep} --margin {args.margin}")
    print("DETECTABLE_LEAK_LOG10_LOWER = {")
    for sw in sweeps:
        md = min_detectable(sw.share, sw.log10_fractions, args.level)
        print(
            f"    # class {sw.class_id} min detectable: "
            + ", ".join(f"{t:g}:{v:.2f}" for t, v in zip(sw.starts_s, md, strict=True))
        )
        edges, lower = detectable_lower_table(sw.starts_s, md, sw.log10_fractions, args.margin)
        comp = catalog.class_by_id(sw.class_id).component
        print(f"    Component.{comp.name}: ({edges}, {lower}),")
        null = sw.null_detected.mean()
        print(f"    # null detection share (nominal runs, same windows): {null:.3f}")
    print("}")
    if args.figure:
        plot_sweeps(sweeps, args.figure, args.level)


def _false_alarm(args: argparse.Namespace) -> None:
    """``false-alarm``: held-out nominal false alarms, cross-fitted and in-sample cutoffs."""
    t0 = time.perf_counter()
    fit = twin_nominal_sensors(args.n_fit, args.fit_seed0, args.workers)
    held = twin_nominal_sensors(args.n_held, args.held_seed0, args.workers)
    print(
        f"fitted on {args.n_fit} nominal runs (seeds {args.fit_seed0}+), scored "
        f"{args.n_held} held-out nominal runs (seeds {args.held_seed0}+)"
    )
    print(
        "| cutoffs | F_ovr > 1 per sample | F_FB > 1 (T=1, 20, 100) | window F > 1 "
        f"| trials with any alarm | trials with >= {MIN_FLAGGED} | flags in worst 5 % "
        "| most in one trial |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for k in (5, 0):
        det = MDistanceDetector(cutoff_folds=k).fit(fit)
        r = nominal_false_alarms(det, held, MIN_FLAGGED)
        label = f"cross-fitted ({k} folds)" if k else "in-sample (paper)"
        fb = ", ".join(f"{v:.2%}" for v in r["fb_per_window"])
        win = ", ".join(f"{v:.2%}" for v in r["window_per_window"])
        print(
            f"| {label} | {r['per_sample']:.2%} | {fb} | {win} | {r['trials_any']:.0%} "
            f"| {r['trials_ge_min_flagged']:.0%} | {r['worst_5pct_share_of_flags']:.0%} "
            f"| {r['max_flagged_in_a_trial']} |"
        )
    print(f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)


def _detector(args: argparse.Namespace) -> tuple[MDistanceDetector, float]:
    """The ``--detector`` of ``fit``, ``sweep`` and ``score`` (loaded, or fitted and saved),
    and when the command started."""
    t0 = time.perf_counter()
    det = fit_or_load(
        args.detector, args.n_nominal, args.nominal_seed0, args.cutoff_folds, args.workers
    )
    print(f"detector: {det!r} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return det, t0


def _fit(args: argparse.Namespace) -> None:
    """``fit``: the detector, fitted on nominal twin runs and saved."""
    _detector(args)


def _sweep(args: argparse.Namespace) -> None:
    """``sweep``: detected share over leak fraction x start time, saved (and drawn)."""
    from propanom_sim import catalog

    det, _ = _detector(args)
    seeds = list(range(args.seed0, args.seed0 + args.seeds))
    sweeps = []
    for c in args.classes:
        if catalog.class_by_id(c).mode is not catalog.FailureMode.INTERNAL_LEAKAGE:
            raise ValueError(f"class {c} is not an internal leak (use 3, 8, 13)")
        sweeps.append(
            leak_sweep(
                det,
                c,
                args.starts,
                args.log10_fractions,
                seeds,
                args.workers,
                args.settle_s,
                args.min_flagged,
                progress=True,
            )
        )
    meta = {
        "classes": args.classes,
        "settle_s": args.settle_s,
        "min_flagged": args.min_flagged,
        "detector": str(args.detector),
    }
    save_sweeps(sweeps, args.out, meta)
    for sw in sweeps:
        md = min_detectable(sw.share, sw.log10_fractions)
        print(
            f"class {sw.class_id}: min detectable log10 fraction by start: "
            + ", ".join(f"{t:g} s: {v:.2f}" for t, v in zip(sw.starts_s, md, strict=True))
        )
        null = sw.null_detected.mean()
        print(f"  null detection share (nominal runs, same windows): {null:.3f}")
    if args.figure:
        plot_sweeps(sweeps, args.figure)


def _score(args: argparse.Namespace) -> None:
    """``score``: detected share per class on generated sets, per leak-bound version."""
    from propanom_sim import catalog, sample_settings

    det, t0 = _detector(args)
    n = args.n_per_class
    nominal = _overall(
        det, simulate_sensors([sample_settings(0, args.seed0 + i) for i in range(n)], args.workers)
    )
    result: dict[str, list[dict]] = {}
    for version in args.leak_bounds:
        classes = (
            args.classes
            if version == args.leak_bounds[-1]
            else [c for c in args.classes if c in LEAK_CLASSES]
        )
        scores = score_generated(
            det,
            classes,
            n,
            args.seed0,
            version,
            args.workers,
            args.settle_s,
            args.min_flagged,
            nominal,
        )
        result[version] = [dataclasses.asdict(s) for s in scores]
        seeds = f"{args.seed0}..{args.seed0 + n - 1}"
        print(f"\nleak bounds {version!r}: {n} trials per class, seeds {seeds}")
        print(
            "| class | name | detected | undetectable (paired) | detected (paired) "
            "| injected samples flagged | null (nominal, same windows) |"
        )
        print("|---|---|---|---|---|---|---|")
        for s in scores:
            name = catalog.class_by_id(s.class_id).name
            cells = (
                s.detected_share,
                1 - s.detected_new_share,
                s.detected_new_share,
                s.injected_flagged_share,
                s.null_share,
            )
            print(f"| {s.class_id} | {name} | " + " | ".join(f"{v:.0%}" for v in cells) + " |")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))
    print(f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)


#: What each subcommand runs.
COMMANDS: dict[str, Callable[[argparse.Namespace], None]] = {
    "fit": _fit,
    "sweep": _sweep,
    "table": _table,
    "false-alarm": _false_alarm,
    "score": _score,
}


def _run(args: argparse.Namespace) -> int:
    try:
        COMMANDS[args.cmd](args)
    except KeyError as exc:  # a sweep file without the arrays it should hold
        raise ValueError(f"missing {exc}") from None
    return 0


def main(argv: list[str] | None = None) -> int:
    """``propanom-detectability``; returns the exit status (bad input: 1, with one line)."""
    args = _parser().parse_args(argv)
    return cli.run_main("propanom-detectability", lambda: _run(args))


if __name__ == "__main__":
    sys.exit(main())
