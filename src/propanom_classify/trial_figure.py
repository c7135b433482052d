"""The paper's Fig. 8-10 layout for one trial: raw sensors, detection fraction, class probabilities.

Used by the demo, the pipeline's ``--plot`` and the experiment's trial figures.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from propanom_sim import catalog

_PHASE_COLORS = ("#dfe9f5", "#f7e6cf", "#e3f2dc")


def _shade(ax, time: np.ndarray, truth: np.ndarray | None) -> None:
    for (_name, a, b), color in zip(catalog.PHASES, _PHASE_COLORS, strict=True):
        ax.axvspan(a, b, color=color, lw=0, zorder=0)
    if truth is not None and np.any(truth > 0):
        on = time[truth > 0]
        ax.axvspan(on.min(), on.max(), color="red", alpha=0.12, lw=0, zorder=0)


def plot_trial_outputs(
    out: Path,
    time: np.ndarray,
    sensors: np.ndarray,
    overall: np.ndarray,
    *,
    truth: np.ndarray | None = None,
    probabilities: Sequence[tuple[str, np.ndarray]] = (),
    title: str = "",
    top_classes: int = 4,
    overall_label: str = "$F_{ovr}$",
    level_label: str = "cutoff (F = 1)",
) -> Path:
    """Write the figure to ``out`` (PNG) and return its path.

    ``probabilities`` is a list of (label, (n, 25) array) panels, e.g. before and after
    relabeling. ``truth`` (n,) class ids shade the injected window. ``overall`` is drawn
    against 1 (``overall_label``, ``level_label``: the detector's F_ovr and its cutoff, or a
    monitor's alarm fraction and its alarm level).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_panels = 3 + len(probabilities)
    fig, axes = plt.subplots(
        n_panels, 1, figsize=(11, 2.3 * n_panels + 1), sharex=True, squeeze=False
    )
    axes = axes[:, 0]
    fig.suptitle(title, fontsize=10)

    ax = axes[0]
    _shade(ax, time, truth)
    for k, (name, unit) in enumerate(zip(catalog.CHANNELS, catalog.CHANNEL_UNITS, strict=True)):
        if unit == "Pa":
            ax.plot(time, sensors[:, k] / 1e6, lw=0.8, label=name)
    ax.set_yscale("log")
    ax.set_ylabel("pressure, MPa")
    ax.legend(fontsize=7, loc="center left")

    ax = axes[1]
    _shade(ax, time, truth)
    for k, (name, unit) in enumerate(zip(catalog.CHANNELS, catalog.CHANNEL_UNITS, strict=True)):
        if unit == "K":
            ax.plot(time, sensors[:, k], lw=0.8, label=name)
    ax.set_ylabel("temperature, K")
    ax.legend(fontsize=7, loc="center left")

    ax = axes[2]
    _shade(ax, time, truth)
    ax.plot(time, overall, color="k", lw=0.8, label=overall_label)
    ax.axhline(1.0, color="red", ls="--", lw=0.8, label=level_label)
    ax.set_yscale("log")
    ax.set_ylabel("detection fraction")
    ax.legend(fontsize=7, loc="upper left")

    for ax, (label, p) in zip(axes[3:], probabilities, strict=True):
        _shade(ax, time, truth)
        shown = np.argsort(np.nanmax(p, axis=0))[::-1][:top_classes]
        for k in shown:
            ax.plot(time, p[:, k], lw=0.9, label=f"{k}: {catalog.CLASSES[k]}")
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel("probability")
        ax.set_title(label, fontsize=9)
        ax.legend(fontsize=7, loc="center left")
    axes[-1].set_xlabel("time since start of operations, s")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
