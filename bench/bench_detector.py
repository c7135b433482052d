"""Bench the M-distance detector: fit, fractions, relabel, streaming; speedup over numpy.

Synthetic data shaped like the twin (2721 samples x 7 channels): smooth per-trial curves plus
correlated noise; anomaly trials get a step in one channel after their start.

    .venv/bin/python bench/bench_detector.py            # N=500 nominal, M=1000 scored
    .venv/bin/python bench/bench_detector.py --quick    # N=200, M=200 (--json PATH)
    NUMBA_NUM_THREADS=2 .venv/bin/python bench/bench_detector.py   # thread count

Throughput is projected to the paper's 15000 trials (fit once on N nominal, relabel all).
The baseline is ``propanom_detect.reference`` (one window start and channel at a time, np.cov
and np.linalg.solve, vectorized over trials), timed on every ``--baseline-every``-th window
start and scaled to all starts (its cost is linear in the starts). The streaming baseline is
what a node without the stream would do: re-run the batch scoring of the whole trial at every
sample. Targets: fit + relabel of 15000 trials < 60 s on 2 cores, stream push p99 < 1 ms.
"""

from __future__ import annotations

import argparse
import time

import numba
import numpy as np

from _table import Row, add_arguments, emit, row
from propanom_detect import MDistanceDetector
from propanom_detect import reference as ref
from propanom_detect.relabel import detect_and_relabel

N_SAMPLES, N_CHANNELS = 2721, 7
PAPER_TRIALS = 15000


def synthetic(n_trials: int, seed: int) -> np.ndarray:
    """``(n_trials, 2721, 7)`` smooth curves with per-trial dispersion and AR(1) noise."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, N_SAMPLES)
    base = np.stack([np.sin((k + 1) * 3 * t) + k * t for k in range(N_CHANNELS)], axis=-1)
    gain = rng.normal(1.0, 0.05, size=(n_trials, 1, N_CHANNELS))
    shift = rng.normal(0.0, 0.05, size=(n_trials, 1, N_CHANNELS))
    noise = lfilter(
        [0.1], [1.0, -0.9], rng.standard_normal((n_trials, N_SAMPLES, N_CHANNELS)), axis=1
    )
    return base[None] * gain + shift + 0.05 * noise


def timed(fn, *args, **kw):
    """``(result, wall s)``."""
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def timed_cpu(fn, *args, **kw):
    """``(result, wall s, process CPU s)``: CPU time is robust to other load on the machine."""
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0, time.process_time() - c0


def baseline(nominal: np.ndarray, x: np.ndarray, det: MDistanceDetector, every: int) -> dict:
    """Reference fit (in-sample) and marginal per-trial scoring cost, scaled to all starts.

    The reference refits the window moments on every call, so a call with 1 trial measures
    the moments and a call with all ``len(x)`` trials adds the scoring; their difference over
    ``len(x) - 1`` is the per-trial cost when the reference scores that many trials at once.
    """
    zn, zx = ref.normalize(nominal, x)
    fit_s = score_s = 0.0
    for spec in det.specs:
        starts = np.arange(0, spec.n_starts(N_SAMPLES), every)
        scale = spec.n_starts(N_SAMPLES) / len(starts)
        args = (spec.size, spec.stride, 1e-4, starts)
        _, t_nom = timed(ref.window_distances, zn, zn, *args)
        t1 = min(timed(ref.window_distances, zn, zx[:1], *args)[1] for _ in range(2))
        tm = min(timed(ref.window_distances, zn, zx, *args)[1] for _ in range(2))
        fit_s += t_nom * scale
        score_s += max(tm - t1, 0.0) / (len(x) - 1) * scale
    return {"fit_s": fit_s, "per_trial_s": score_s}


def bench_stream(det: MDistanceDetector, trial: np.ndarray) -> np.ndarray:
    """Per-push wall time (s) over one whole trial, after a warm-up trial."""
    for _ in range(2):  # the first trial warms up
        stream = det.stream()
        times = np.empty(N_SAMPLES)
        for i in range(N_SAMPLES):
            t0 = time.perf_counter()
            stream.push(i, trial[i])
            times[i] = time.perf_counter() - t0
        stream.flush()
    return times


def rows(
    quick: bool = True,
    nominal_trials: int | None = None,
    scored_trials: int | None = None,
    baseline_trials: int | None = None,
    baseline_every: int | None = None,
) -> list[Row]:
    """Projected fit + relabel and scoring against the numpy reference; streaming against
    re-running the batch scoring of the whole trial at every sample."""
    n_nom = nominal_trials or (200 if quick else 500)
    n_scored = scored_trials or (200 if quick else 1000)
    n_base = baseline_trials or (32 if quick else 64)
    every = baseline_every or (40 if quick else 10)
    threads = numba.get_num_threads()

    nominal = synthetic(n_nom, 1)
    x = synthetic(n_scored, 2)
    rng = np.random.default_rng(3)
    class_id = rng.integers(0, 25, size=n_scored)
    start = rng.integers(200, 2500, size=n_scored)
    for i in np.flatnonzero(class_id):
        x[i, start[i] : start[i] + 300, rng.integers(N_CHANNELS)] += 0.5

    det = MDistanceDetector()
    det.fit(nominal[:10])  # compile
    _, t_fit, c_fit = timed_cpu(det.fit, nominal)
    det.anomalous(x[:8])
    _, t_anom, _ = timed_cpu(det.anomalous, x)
    _, t_rel, c_rel = timed_cpu(detect_and_relabel, det, x, class_id, start)
    n_anom = int((class_id != 0).sum())  # only anomaly trials are scored by relabel
    proj = t_fit + PAPER_TRIALS * t_rel / n_anom
    proj_cpu = c_fit + PAPER_TRIALS * c_rel / n_anom
    base = baseline(nominal, x[:n_base], det, every)
    base_proj = base["fit_s"] + PAPER_TRIALS * base["per_trial_s"]
    times = bench_stream(det, x[0])
    # A node without the stream would re-score the whole trial at each sample.
    batch_push = float(np.median([timed(det.fractions, x[:1])[1] for _ in range(5)]))
    p99 = float(np.percentile(times, 99))
    rate = n_scored / t_anom
    setup = f"{n_nom} nominal, numba threads={threads}"
    return [
        row(
            f"detector: fit + relabel {PAPER_TRIALS} trials (projected, {setup})",
            f"{proj:.0f} s ({proj_cpu:.0f} CPU s)",
            f"{base_proj:.0f} s (numpy reference, 1/{every} of starts timed)",
            base_proj / proj,
            "< 60 s on 2 cores (paper: 5364 s)",
            proj < 60,
        ),
        row(
            f"detector: scoring F_ovr ({n_scored} trials, {setup})",
            f"{rate:.0f} trials/s",
            f"{1 / base['per_trial_s']:.0f} trials/s (numpy reference, {n_base} at once)",
            rate * base["per_trial_s"],
        ),
        row(
            f"detector: stream push per sample ({N_SAMPLES} pushes, numba threads={threads})",
            f"mean {times.mean() * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us",
            f"{batch_push * 1e6:.0f} us (batch fractions of the whole trial per sample)",
            batch_push / times.mean(),
            "p99 < 1 ms",
            p99 < 1e-3,
        ),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    parser.add_argument("--nominal", type=int, default=None, help="N nominal (500; quick 200)")
    parser.add_argument("--scored", type=int, default=None, help="M scored (1000; quick 200)")
    parser.add_argument(
        "--baseline-trials",
        type=int,
        default=None,
        help="batch the baseline scores at once (64; quick 32)",
    )
    parser.add_argument("--baseline-every", type=int, default=None, help="(10; quick 40)")
    args = parser.parse_args(argv)
    out = rows(args.quick, args.nominal, args.scored, args.baseline_trials, args.baseline_every)
    emit(out, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
