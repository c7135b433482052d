"""Reproduce the paper's Fig. 5 and Fig. A.2 on the Table A.2 GP data.

``python -m propanom_detect.studies.gp_figures [--out docs/figures] [--quick]`` writes
``gp_fig5.png`` (nominal vs anomaly draws and the anomaly's detection fractions: forward,
backward, forward-backward) and ``gp_figA2.png`` (per-sample detection F1 of ``F_FB > 1``
against window size, one line per anomaly duration; F1 from ``sklearn.metrics.f1_score``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from propanom_detect.detector import MDistanceDetector
from propanom_detect.studies import gp
from propanom_detect.windows import forward_backward
from propanom_sim import cli

GP_CHANNELS = ("y",)


def fit_gp_detector(nominal: np.ndarray, size: int, cutoff_folds: int = 5) -> MDistanceDetector:
    """A one-window, stride-1 detector on GP draws ``(N, n)``."""
    return MDistanceDetector((size,), (1,), cutoff_folds=cutoff_folds).fit(
        nominal[:, :, None], channels=GP_CHANNELS
    )


def sided_fractions(det: MDistanceDetector, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """Forward-only, backward-only and forward-backward fractions ``(M, n)`` of draws ``y``."""
    wf = det.window_fractions(y[:, :, None], per_channel=False)[0]
    return forward_backward(wf.fraction, wf.spec.span, y.shape[1])


def f1_table(
    sizes: tuple[int, ...],
    durations: tuple[float, ...],
    n_nominal: int,
    n_anomaly: int,
    n_points: int,
    seed: int,
) -> np.ndarray:
    """``(len(durations), len(sizes))`` detection F1 of ``F_FB > 1`` on fresh anomaly draws."""
    from sklearn.metrics import f1_score

    rng = np.random.default_rng(seed)
    t = gp.grid(n_points)
    nominal = gp.nominal_trials(n_nominal, t, rng)
    out = np.empty((len(durations), len(sizes)))
    dets = {size: fit_gp_detector(nominal, size) for size in sizes}
    for i, dur in enumerate(durations):
        anom = gp.anomaly_trials(t, gp.random_windows(n_anomaly, dur, rng), rng)
        for j, size in enumerate(sizes):
            fb = sided_fractions(dets[size], anom.y)[2]
            out[i, j] = f1_score(anom.truth.ravel(), (fb > 1).ravel())
    return out


def figure5(path: Path, n_points: int = 200, seed: int = 5, size: int = 10) -> None:
    """Fig. 5: (a) nominal and anomaly draws, (b) detection fractions of the anomaly draws."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(seed)
    t = gp.grid(n_points)
    a, b = 0.4, 0.6
    nominal = gp.nominal_trials(200, t, rng)
    anom = gp.anomaly_trials(t, [(a, b)] * 5, rng)
    det = fit_gp_detector(nominal, size)
    fwd, bwd, fb = sided_fractions(det, anom.y)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for k in range(20):
        ax1.plot(t, nominal[k], color="0.6", lw=0.8, label="nominal" if k == 0 else None)
    for k in range(len(anom.y)):
        ax1.plot(t, anom.y[k], color="C3", lw=1.0, label="anomaly" if k == 0 else None)
    ax1.axvspan(a, b, color="C3", alpha=0.08)
    ax1.set_ylabel("y(t)")
    ax1.set_title(f"(a) GP draws, Table A.2 kernels, anomaly window [{a}, {b}]")
    ax1.legend(loc="upper left")
    k = 0
    ax2.semilogy(t, fwd[k], color="C0", lw=1, label=f"forward window ({size} samples)")
    ax2.semilogy(t, bwd[k], color="C2", lw=1, label="backward window")
    ax2.semilogy(t, fb[k], color="k", lw=2, label="F_FB = min(forward, backward)")
    ax2.axhline(1.0, color="C3", ls="--", lw=1, label="F = 1")
    ax2.axvspan(a, b, color="C3", alpha=0.08, label="true anomaly")
    ax2.set_xlabel("t")
    ax2.set_ylabel("detection fraction F")
    ax2.set_title("(b) detection fractions of the first anomaly draw")
    ax2.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def figure_a2(path: Path, quick: bool = False, n_points: int = 200, seed: int = 6) -> np.ndarray:
    """Fig. A.2: detection F1 against window size and anomaly duration; returns the table."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = (1, 2, 5, 10, 20, 40) if quick else (1, 2, 3, 5, 8, 10, 15, 20, 30, 40, 60)
    durations = (0.05, 0.1, 0.2, 0.4)
    table = f1_table(sizes, durations, 200, 20 if quick else 100, n_points, seed)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for i, dur in enumerate(durations):
        ax.plot(
            sizes,
            table[i],
            marker="o",
            label=f"duration {dur} ({dur * (n_points - 1):.0f} samples)",
        )
    ax.set_xscale("log")
    ax.set_xlabel(f"window size T (samples of {n_points} on t in [0, 1])")
    ax.set_ylabel("per-sample detection F1 of F_FB > 1")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("M-distance F1 vs window size and anomaly duration (GP data)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return table


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``propanom-gp-figures``; returns the exit status."""
    parser = cli.Parser(prog="propanom-gp-figures", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/figures"))
    parser.add_argument("--quick", action="store_true", help="fewer window sizes and draws")
    args = parser.parse_args(argv)
    return cli.run_main("propanom-gp-figures", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    args.out.mkdir(parents=True, exist_ok=True)
    figure5(args.out / "gp_fig5.png")
    table = figure_a2(args.out / "gp_figA2.png", quick=args.quick)
    print("F1 (rows: durations 0.05, 0.1, 0.2, 0.4; columns: window sizes)")
    print(np.array2string(table, precision=3))
    print(f"wrote {args.out / 'gp_fig5.png'} and {args.out / 'gp_figA2.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
