"""``propanom-plot-trial``: the paper's Fig. 2 for one trial (pressures, tank vs bands, phases).

Usage: propanom-plot-trial --class ID --seed S --out FILE.png [--compare-nominal]
"""

from __future__ import annotations

import sys

import numpy as np

from propanom_sim import catalog, cli

_PHASE_COLORS = ("#dfe9f5", "#f7e6cf", "#e3f2dc")


def _shade_phases(ax) -> None:
    for (_name, a, b), color in zip(catalog.PHASES, _PHASE_COLORS, strict=True):
        ax.axvspan(a, b, color=color, lw=0, zorder=0)


def plot_trial(trial, out: str, nominal=None) -> None:
    """Write the figure of ``trial`` (optionally over the fault-free ``nominal``) to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = trial.settings
    t = trial.time
    x = trial.sensors
    zoom = trial.class_id != 0 and not catalog.is_novel(trial.class_id)  # a valve to zoom on
    n_rows = 5 if zoom else 4
    ratios = [1.2, 1.6, 1.0, 0.8, 1.2][:n_rows]
    fig, axes = plt.subplots(
        n_rows, 1, figsize=(11, 3.0 * n_rows), gridspec_kw={"height_ratios": ratios}
    )
    for a in axes[1:4]:
        a.sharex(axes[0])
    title = f"class {trial.class_id}: {catalog.class_name(trial.class_id)}  (seed {s.seed})"
    if trial.class_id:
        title += f"\nanomaly {trial.anomaly_start:.2f}-{trial.anomaly_end:.2f} s"
    fig.suptitle(title)

    ax = axes[0]
    _shade_phases(ax)
    if nominal is not None:
        ax.plot(t, nominal.sensors_true[:, 0] / 1e6, color="0.6", lw=0.8, label="nominal")
        ax.plot(t, nominal.sensors_true[:, 2] / 1e6, color="0.6", lw=0.8)
    ax.plot(t, x[:, 0] / 1e6, lw=0.9, label="Tower")
    ax.plot(t, x[:, 2] / 1e6, lw=0.9, label="Helium Bottle")
    ax.axhspan(s.tower_band_low_pa / 1e6, s.tower_band_high_pa / 1e6, color="C0", alpha=0.12)
    ax.axhspan(s.bottle_band_low_pa / 1e6, s.bottle_band_high_pa / 1e6, color="C1", alpha=0.12)
    ax.set_ylabel("pressure, MPa")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Tower and Helium Bottle pressures (shaded: SOV-TOW, SOV-HB bands)", fontsize=9)

    ax = axes[1]
    _shade_phases(ax)
    if nominal is not None:
        ax.plot(t, nominal.sensors_true[:, 4] / 1e3, color="0.6", lw=0.8, label="nominal")
    ax.plot(t, x[:, 4] / 1e3, color="C3", lw=0.9, label="Prop Tank ullage")
    ax.axhline(s.lrv_crack_pa / 1e3, color="k", ls="--", lw=0.7, label="LRV crack")
    ax.axhline(s.lrv_reseat_pa / 1e3, color="k", ls=":", lw=0.7, label="LRV reseat")
    bands = [
        (1100.0, 1125.0, s.valve_test_band_low_pa, s.valve_test_band_high_pa),
        (1200.0, 1215.0, s.prelaunch1_band_low_pa, s.prelaunch1_band_high_pa),
        (1215.0, 1230.0, s.prelaunch2_band_low_pa, s.prelaunch2_band_high_pa),
        (1230.0, 1250.0, s.prelaunch3_band_low_pa, s.prelaunch3_band_high_pa),
    ]
    for i, (a, b, lo, hi) in enumerate(bands):
        ax.fill_between(
            [a, b],
            lo / 1e3,
            hi / 1e3,
            color="C2",
            alpha=0.35,
            label="SOV-PT bands" if i == 0 else None,
        )
    for name, a, _ in catalog.PHASES:
        ax.text(a + 5, 0.98, name, transform=ax.get_xaxis_transform(), fontsize=8, va="top")
    ax.set_ylabel("ullage pressure, kPa")
    ax.legend(loc="upper left", fontsize=8, bbox_to_anchor=(0.0, 0.9))

    ax = axes[2]
    _shade_phases(ax)
    for i, label in ((1, "Tower"), (3, "Bottle"), (5, "ullage")):
        ax.plot(t, x[:, i], lw=0.8, label=label)
    ax.set_ylabel("temperature, K")
    ax2 = ax.twinx()
    ax2.plot(t, x[:, 6], color="k", lw=0.8, label="LO2 level")
    ax2.set_ylabel("LO2 level, m")
    ax.legend(loc="lower left", fontsize=8)
    ax2.legend(loc="lower right", fontsize=8)

    ax = axes[3]
    _shade_phases(ax)
    for i in range(len(catalog.VALVES)):
        ax.plot(t, trial.valve_position[:, i] * 0.8 + i, lw=0.8)
    ax.plot(t, trial.lrv_lockup * 0.8 + 5, color="k", lw=0.8)
    ax.set_yticks(np.arange(6) + 0.4, [*catalog.VALVES, "lockup"], fontsize=8)
    ax.set_xlabel("time, s")
    ax.set_xlim(0, catalog.DURATION)
    if zoom:
        for a in axes[:4]:
            a.axvspan(
                trial.anomaly_start,
                max(trial.anomaly_end, trial.anomaly_start + 2.0),
                color="red",
                alpha=0.15,
                lw=0,
            )
        _zoom_panel(axes[4], trial, nominal)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


_ZOOM_CHANNEL = {
    "SOV-TOW": (0, 0, 1e6, "Tower pressure, MPa"),
    "SOV-HB": (2, 1, 1e6, "Bottle pressure, MPa"),
    "SOV-PT1,2": (4, 2, 1e3, "ullage pressure, kPa"),
    "LRV": (4, 4, 1e3, "ullage pressure, kPa"),
}


def _zoom_panel(ax, trial, nominal) -> None:
    """Close-up of the faulty valve and the pressure it acts on around the fault start."""
    comp = catalog.class_by_id(trial.class_id).component
    ch, valve, scale, label = _ZOOM_CHANNEL[comp.value]
    center = trial.anomaly_start
    if trial.anomaly_end >= catalog.DURATION:
        # A fault lasting to the end shows when the valve next acts: zoom there.
        acts = [t for t, v, _ in trial.events if v == catalog.VALVES[valve] and t >= center]
        if acts:
            center = acts[0]
    a = max(center - 15.0, 0.0)
    b = min(max(min(trial.anomaly_end, center + 45.0), center) + 45.0, catalog.DURATION)
    sel = (trial.time >= a) & (trial.time <= b)
    t = trial.time[sel]
    if nominal is not None:
        ax.plot(t, nominal.sensors_true[sel, ch] / scale, color="0.6", lw=1.0, label="nominal")
    ax.plot(t, trial.sensors[sel, ch] / scale, color="C3", lw=1.0, label="with fault")
    ax.axvspan(
        trial.anomaly_start,
        min(max(trial.anomaly_end, trial.anomaly_start + 0.5), b),
        color="red",
        alpha=0.15,
        lw=0,
    )
    ax.set_ylabel(label)
    ax.set_xlabel("time, s (close-up of the fault)")
    ax2 = ax.twinx()
    ax2.step(
        t,
        trial.valve_position[sel, valve],
        where="post",
        color="C0",
        lw=0.9,
        label=f"{catalog.VALVES[valve]} position",
    )
    ax2.step(
        t,
        trial.valve_command[sel, valve] * 1.0,
        where="post",
        color="C0",
        lw=0.7,
        ls=":",
        label="command",
    )
    ax2.set_ylim(-0.05, 1.3)
    ax2.set_ylabel("valve position")
    ax.legend(loc="upper left", fontsize=8)
    ax2.legend(loc="upper right", fontsize=8)
    ax.set_xlim(a, b)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``propanom-plot-trial``; returns the exit status."""
    parser = cli.Parser(prog="propanom-plot-trial", description=__doc__)
    parser.add_argument("--class", dest="class_id", type=int, default=0, help="class id 0-24")
    parser.add_argument("--seed", type=int, default=0, help="trial seed (>= 0)")
    parser.add_argument("--out", required=True, help="output PNG path")
    parser.add_argument(
        "--compare-nominal",
        action="store_true",
        help="overlay the fault-free run of the same seed (grey)",
    )
    args = parser.parse_args(argv)

    def body() -> int:
        from propanom_sim import sample_settings, simulate

        settings = sample_settings(args.class_id, args.seed)
        trial = simulate(settings)
        compare = args.compare_nominal and args.class_id != 0
        nominal = simulate(sample_settings(0, args.seed)) if compare else None
        plot_trial(trial, args.out, nominal)
        print(args.out)
        return 0

    return cli.run_main("propanom-plot-trial", body)


if __name__ == "__main__":
    sys.exit(main())
