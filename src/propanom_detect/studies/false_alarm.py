"""Per-sample false-alarm rate on held-out nominal trials: cross-fitted vs in-sample cutoffs.

``python -m propanom_detect.studies.false_alarm [--twin-fit N --twin-held M]`` fits the detector on
one set of nominal trials and counts ``F_ovr > 1`` (and ``F_FB > 1`` per window size, and
the raw window fraction ``F > 1``) on another, for ``cutoff_folds = 5`` and ``0``. Data: the
Table A.2 GP draws and, when ``--twin-fit`` is given, nominal runs of the digital twin.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import numpy as np

from propanom_detect.detector import MDistanceDetector
from propanom_detect.nominal import twin_nominal_sensors
from propanom_sim import cli


def nominal_false_alarms(
    det: MDistanceDetector, held: np.ndarray, min_flagged: int | None = None
) -> dict[str, object]:
    """False alarms of ``det`` on held-out nominal runs ``(M, n, P)``: per sample and per trial.

    The one computation of them (``propanom-false-alarm`` and ``propanom-detectability
    false-alarm``). ``min_flagged``: also the share of trials with at least that many flagged
    samples (``trials_ge_min_flagged``; the detectability study's detection criterion).
    """
    res = det.fractions(held, per_channel=False)
    wf = det.window_fractions(held, per_channel=False)
    alarm = res.overall > 1.0
    n = alarm.sum(axis=1)
    worst = np.sort(n)[::-1][: max(1, round(0.05 * n.size))]
    out = {
        "cutoff_folds": det.cutoff_folds,
        "per_sample": float(alarm.mean()),
        "fb_per_window": [
            float(np.nanmean(res.forward_backward[:, w] > 1)) for w in range(len(wf))
        ],
        "window_per_window": [float(np.mean(w.fraction > 1)) for w in wf],
        "trials_any": float(np.mean(n > 0)),
        "worst_5pct_share_of_flags": float(worst.sum() / max(1, n.sum())),
        "max_flagged_in_a_trial": int(n.max()),
    }
    if min_flagged is not None:
        out["trials_ge_min_flagged"] = float(np.mean(n >= min_flagged))
    return out


def false_alarm_rates(
    fit_nominal: np.ndarray,
    held_nominal: np.ndarray,
    channels: Sequence[str] | None = None,
    folds: Sequence[int] = (5, 0),
    **detector_args,
) -> dict[int, dict[str, object]]:
    """Rates per ``cutoff_folds`` value: ``overall``, ``fb`` (per window), ``window``.

    Each is :func:`nominal_false_alarms` of the detector fitted with those folds.
    """
    out = {}
    for k in folds:
        det = MDistanceDetector(cutoff_folds=k, **detector_args).fit(fit_nominal, channels)
        r = nominal_false_alarms(det, held_nominal)
        out[k] = {
            "overall": r["per_sample"],
            "fb": r["fb_per_window"],
            "window": r["window_per_window"],
            "windows": det.windows,
        }
    return out


def _print(name: str, rates: dict[int, dict[str, object]], n_fit: int, n_held: int) -> None:
    print(f"\n{name}: fitted on {n_fit} nominal trials, scored {n_held} held-out nominal trials")
    print("| cutoffs | F_ovr > 1 | F_FB > 1 per window | window F > 1 per window |")
    print("|---|---|---|---|")
    for k, r in rates.items():
        label = f"cross-fitted ({k} folds)" if k else "in-sample (paper)"
        fb = ", ".join(f"T={w}: {v:.2%}" for w, v in zip(r["windows"], r["fb"], strict=True))
        win = ", ".join(f"{v:.2%}" for v in r["window"])
        print(f"| {label} | {r['overall']:.2%} | {fb} | {win} |")


def gp_nominal(n_trials: int, seed: int, n_points: int = 200) -> np.ndarray:
    """``(n_trials, n_points, 1)`` nominal GP draws."""
    from propanom_detect.studies import gp

    rng = np.random.default_rng(seed)
    return gp.nominal_trials(n_trials, gp.grid(n_points), rng)[:, :, None]


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``propanom-false-alarm``; returns the exit status."""
    parser = cli.Parser(prog="propanom-false-alarm", description=__doc__.splitlines()[0])
    parser.add_argument("--gp-fit", type=int, default=200)
    parser.add_argument("--gp-held", type=int, default=2000)
    parser.add_argument("--twin-fit", type=int, default=0, help="0: skip the twin")
    parser.add_argument("--twin-held", type=int, default=200)
    args = parser.parse_args(argv)
    return cli.run_main("propanom-false-alarm", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    gp_fit, gp_held = gp_nominal(args.gp_fit, 1), gp_nominal(args.gp_held, 2)
    _print(
        "GP (Table A.2), windows (1, 20, 100) strides (1, 1, 5), 200 points",
        false_alarm_rates(gp_fit, gp_held, ("y",)),
        args.gp_fit,
        args.gp_held,
    )
    if args.twin_fit:
        t0 = time.perf_counter()
        fit = twin_nominal_sensors(args.twin_fit, 100_000)
        held = twin_nominal_sensors(args.twin_held, 200_000)
        print(
            f"(simulated {args.twin_fit + args.twin_held} twin trials in "
            f"{time.perf_counter() - t0:.0f} s)"
        )
        _print(
            "digital twin, default windows",
            false_alarm_rates(fit, held),
            args.twin_fit,
            args.twin_held,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
