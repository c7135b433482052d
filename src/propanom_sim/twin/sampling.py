"""Drawing one trial's settings: ``sample_settings(class_id, seed)``.

The dispersions are the nominal trial of the seed
(:func:`~propanom_sim.twin.settings.nominal_settings`);
the anomaly's fields are drawn from ``SeedSequence([seed, 1, class_id])`` on the ranges in
``settings`` (paper Table A.1, and the ``NOVEL_*`` constants for out-of-catalog faults).
Start times are drawn where the fault is exercised: the dispersed plant is first run without
its fault (:func:`~propanom_sim.twin.kernel.fault_free_events`), and the draw uses that run's valve
events (docs/plant.md). ``settings`` holds the value type and its ranges, ``kernel`` runs the
plant, and this module sits above both.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import numpy as np

from propanom_sim import catalog
from propanom_sim.catalog import Component, Duration, FailureMode, NovelMode
from propanom_sim.twin.design import PlantDesign
from propanom_sim.twin.kernel import fault_free_events
from propanom_sim.twin.plant_design import SENSOR_NOISE_SIGMA, T_UNLOCK_S
from propanom_sim.twin.settings import (
    DEFAULT_LEAK_BOUNDS,
    FAIL_OPEN_FRACTION,
    HIGH_CRACK_SHIFT,
    HIGH_RESEAT_SHIFT,
    LEAK_BOUND_VERSIONS,
    LOW_CRACK_SHIFT,
    LOW_RESEAT_SHIFT,
    MEDIUM_DURATION_S,
    MODE_PARAMETER,
    NOVEL_BIAS_SIGMAS,
    NOVEL_BOTTLE_LEAK_LOG10_CDA,
    NOVEL_CHATTER_DURATION_S,
    NOVEL_DRIFT_SIGMAS,
    NOVEL_DRIFT_START_S,
    NOVEL_DRIFT_TIME_S,
    NOVEL_DROPOUT_DURATION_S,
    NOVEL_LEAK_START_S,
    NOVEL_LOX_FAST_FACTOR,
    NOVEL_LOX_SLOW_FACTOR,
    NOVEL_MODE_PARAMETERS,
    NOVEL_NOISE_DURATION_S,
    NOVEL_NOISE_FACTOR,
    NOVEL_SAG_PA,
    NOVEL_SAG_RAMP_S,
    NOVEL_STEP_START_S,
    NOVEL_ULLAGE_LEAK_LOG10_CDA,
    NOVEL_VALVE_DROPOUT_DURATION_S,
    NOVEL_WINDOWED,
    SHORT_DURATION_S,
    SLOW_CLOSING_DELAY_S,
    SLOW_OPENING_DELAY_S,
    START_MARGIN_S,
    TrialSettings,
    bounded_normal,
    generator_leak_log10_bounds,
    nominal_settings,
)


def _valve_of(component: Component) -> str:
    return {
        Component.SOV_TOW: "SOV-TOW",
        Component.SOV_HB: "SOV-HB",
        Component.SOV_PT: "SOV-PT1",
        Component.LRV: "LRV",
    }[component]


def _open_intervals(events, valve: str) -> list[tuple[float, float]]:
    """Commanded-open intervals of ``valve`` from an event list."""
    out = []
    t_open = None
    for t, v, kind in events:
        if v != valve:
            continue
        if kind in ("open", "crack") and t_open is None:
            t_open = t
        elif kind in ("close", "reseat", "lockup") and t_open is not None:
            out.append((t_open, t))
            t_open = None
    if t_open is not None:
        out.append((t_open, catalog.DURATION))
    return out


def _draw_start(rng, cls: catalog.AnomalyClass, events, duration: float) -> float:
    """Start time where the fault is exercised, from the fault-free run's ``events``."""
    comp = cls.component
    assert comp is not None
    valve = _valve_of(comp)
    mode = cls.mode
    t_max = catalog.DURATION - START_MARGIN_S
    intervals = _open_intervals(events, valve)
    if mode is FailureMode.FAIL_CLOSED and intervals:
        # The window covers an open command: the valve fails to open when commanded. A
        # command in the run's first second (the first SOV-TOW/HB top-ups, ~0.5 s) may be covered
        # from the run's start; a floor above the command would put the window over an open
        # valve, a fault that then looks like a closing (an uncommanded stroke) instead.
        if valve == "LRV":
            # The LRV's relief at unlock is its one high-flow opening: the tank stands far
            # above the crack pressure, so a relief held shut shows in the ullage pressure and
            # the seat switch. Shut at an ordinary crack it opens a second late at a pressure
            # inside the crack's own dispersion, invisible (docs/monitor.md).
            intervals = [iv for iv in intervals if iv[0] == T_UNLOCK_S] or intervals
        t_open, _ = intervals[int(rng.integers(len(intervals)))]
        start = t_open - rng.uniform(0.05, 0.35 * duration)
        return float(min(max(start, 0.0), catalog.DURATION - duration - 1.0))
    if mode is FailureMode.FAIL_OPEN:
        start = 0.0
        for _ in range(200):
            start = float(rng.uniform(START_MARGIN_S, catalog.DURATION - duration - 1.0))
            end = start + duration
            if not any(a < end + 0.5 and b > start - 0.5 for a, b in intervals):
                break
        return start
    if mode is FailureMode.INTERNAL_LEAKAGE:
        return float(rng.uniform(START_MARGIN_S, catalog.DURATION - duration - 1.0))
    if mode is FailureMode.LOCKUP_FAILURE:
        return float(rng.uniform(START_MARGIN_S, 1195.0))
    kinds = {
        FailureMode.SLOW_OPENING: ("open", "crack"),
        FailureMode.SLOW_CLOSING: ("close", "reseat"),
        FailureMode.HIGH_CRACK: ("crack",),
        FailureMode.LOW_CRACK: ("crack",),
        FailureMode.HIGH_RESEAT: ("reseat",),
        FailureMode.LOW_RESEAT: ("reseat",),
        FailureMode.FAIL_CLOSED: ("open", "crack"),
    }[mode]
    times = [t for t, v, k in events if v == valve and k in kinds]
    if mode in (FailureMode.HIGH_CRACK, FailureMode.LOW_CRACK):
        # The crack at unlock starts far above any crack pressure: it exercises no threshold.
        times = [t for t in times if t != T_UNLOCK_S]
    if not times:
        return float(rng.uniform(START_MARGIN_S, t_max))
    # Start before the last time the fault is exercised (so it shows at least once).
    hi = max(times) - min(0.5, 0.5 * max(times))
    lo = min(START_MARGIN_S, 0.5 * hi)
    return float(rng.uniform(lo, hi))


def sample_settings(
    class_id: int,
    seed: int,
    *,
    leak_bounds: str = DEFAULT_LEAK_BOUNDS,
    overrides: Mapping[str, float] | None = None,
    design: PlantDesign | None = None,
) -> TrialSettings:
    """Draw the settings of one trial of ``class_id`` for ``seed`` (>= 0).

    ``class_id``: a trained class (0..24) or an out-of-catalog fault (``catalog.NOVEL``,
    100 up; evaluation only), drawn from ``SeedSequence([seed, 1, class_id])`` on the same
    dispersions as the nominal trial of the seed.

    ``leak_bounds`` picks the internal-leak bounds (:data:`LEAK_BOUND_VERSIONS`); it changes
    only the leak fraction, never the random stream, so both versions share start times.
    ``overrides`` replaces anomaly fields after the draw (a study, not the generator): any of
    ``anomaly_start_s``, ``anomaly_end_s`` and the class's parameter field (e.g.
    ``leak_area_fraction``). Moving ``anomaly_start_s`` alone keeps the drawn duration.
    The result is validated as usual (leaks: :data:`LEAK_LOG10_LIMITS`).
    ``design`` is the build of the plant the trial runs on (default: the twin's design
    numbers); the draws do not depend on it, but start times placed on valve events are
    placed on that plant's events.
    """
    if leak_bounds not in LEAK_BOUND_VERSIONS:
        raise ValueError(f"leak_bounds must be one of {LEAK_BOUND_VERSIONS}, got {leak_bounds!r}")
    drawn = _sample_settings(class_id, seed, leak_bounds, design)
    if not overrides:
        return drawn
    return _apply_overrides(drawn, overrides)


def _apply_overrides(s: TrialSettings, overrides: Mapping[str, float]) -> TrialSettings:
    novel = s.novel
    if novel is not None:
        mode = NovelMode(novel.mode)
        allowed = {"anomaly_start_s", *NOVEL_MODE_PARAMETERS[mode]}
        if mode in NOVEL_WINDOWED:
            allowed.add("anomaly_end_s")
        bad = sorted(set(overrides) - allowed)
        if bad:
            raise ValueError(
                f"cannot override {', '.join(bad)} for class {novel.id} ({novel.name}); "
                f"allowed: {', '.join(sorted(allowed))}"
            )
        kw = {k: float(v) for k, v in overrides.items()}
        if "anomaly_start_s" in kw and "anomaly_end_s" not in kw and mode in NOVEL_WINDOWED:
            kw["anomaly_end_s"] = kw["anomaly_start_s"] + (s.anomaly_end_s - s.anomaly_start_s)
        return dataclasses.replace(s, **kw)
    cls = s.trained_class
    allowed = {"anomaly_start_s", "anomaly_end_s"}
    if MODE_PARAMETER[cls.mode] is not None:
        allowed.add(str(MODE_PARAMETER[cls.mode]))
    if cls.mode is FailureMode.NOMINAL:
        allowed = set()
    bad = sorted(set(overrides) - allowed)
    if bad:
        raise ValueError(
            f"cannot override {', '.join(bad)} for class {cls.id} ({cls.name}); "
            f"allowed: {', '.join(sorted(allowed)) or 'nothing'}"
        )
    kw = {k: float(v) for k, v in overrides.items()}
    if (
        "anomaly_start_s" in kw
        and "anomaly_end_s" not in kw
        and cls.duration is not Duration.TO_END
    ):
        kw["anomaly_end_s"] = kw["anomaly_start_s"] + (s.anomaly_end_s - s.anomaly_start_s)
    return dataclasses.replace(s, **kw)


def _sample_novel(
    f: catalog.NovelFault, seed: int, design: PlantDesign | None = None
) -> TrialSettings:
    """Draw an out-of-catalog fault trial on the dispersions of the nominal trial of ``seed``."""
    base = nominal_settings(seed, design)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1, int(f.id)]))
    mode = NovelMode(f.mode)
    end = catalog.DURATION
    extra: dict[str, float] = {}
    if f.kind == catalog.NovelKind.INSTRUMENT:
        start, end = _instrument_window(f, rng, base)
    elif f.channel is not None:
        sigma = SENSOR_NOISE_SIGMA[f.channel_index]
        if mode in NOVEL_WINDOWED:
            bounds = (
                NOVEL_NOISE_DURATION_S
                if mode is NovelMode.NOISE_BURST
                else NOVEL_DROPOUT_DURATION_S
            )
            duration = bounded_normal(rng, *bounds)
            start = float(rng.uniform(START_MARGIN_S, catalog.DURATION - START_MARGIN_S - duration))
            end = start + duration
        else:
            lo, hi = NOVEL_DRIFT_START_S if mode is NovelMode.DRIFT else NOVEL_STEP_START_S
            start = float(rng.uniform(lo, hi))
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        if mode is NovelMode.BIAS:
            extra["sensor_bias"] = sign * bounded_normal(rng, *NOVEL_BIAS_SIGMAS) * sigma
        elif mode is NovelMode.DRIFT:
            size = bounded_normal(rng, *NOVEL_DRIFT_SIGMAS) * sigma
            extra["sensor_drift_rate_per_s"] = (
                sign * size / bounded_normal(rng, *NOVEL_DRIFT_TIME_S)
            )
        elif mode is NovelMode.NOISE_BURST:
            extra["sensor_noise_sigma"] = bounded_normal(rng, *NOVEL_NOISE_FACTOR) * sigma
    elif mode in (NovelMode.BOTTLE_LEAK, NovelMode.ULLAGE_LEAK):
        start = float(rng.uniform(*NOVEL_LEAK_START_S))
        bounds = (
            NOVEL_BOTTLE_LEAK_LOG10_CDA
            if mode is NovelMode.BOTTLE_LEAK
            else NOVEL_ULLAGE_LEAK_LOG10_CDA
        )
        extra["external_leak_cda_m2"] = 10.0 ** bounded_normal(rng, *bounds)
    elif mode is NovelMode.SOURCE_SAG:
        depth = bounded_normal(rng, *NOVEL_SAG_PA)
        ramp = bounded_normal(rng, *NOVEL_SAG_RAMP_S)
        # The sag shows when SOV-TOW refills the Tower: the ramp is half to fully developed
        # at a refill of the fault-free run (a random one after the first seconds).
        opens = [
            t for t, v, k in fault_free_events(base) if v == "SOV-TOW" and k == "open" and t > 30.0
        ]
        if opens:
            t_open = opens[int(rng.integers(len(opens)))]
            start = max(t_open - float(rng.uniform(0.5, 1.0)) * ramp, START_MARGIN_S)
        else:
            start = float(rng.uniform(START_MARGIN_S, 1100.0))
        extra["source_sag_pa"] = depth
        extra["source_sag_ramp_s"] = ramp
    elif mode is NovelMode.PT1_FAIL_CLOSED:
        # Just before an open command of SOV-PT1 (the valve test and pre-launch cycles).
        opens = [t for t, v, k in fault_free_events(base) if v == "SOV-PT1" and k == "open"]
        if opens:
            t_open = opens[int(rng.integers(len(opens)))]
            start = max(t_open - float(rng.uniform(0.05, 2.0)), START_MARGIN_S)
        else:
            start = float(rng.uniform(1095.0, 1245.0))
    else:  # LO2 loading rate, from a start inside the first half of the fast fill
        bounds = NOVEL_LOX_SLOW_FACTOR if mode is NovelMode.LOX_SLOW else NOVEL_LOX_FAST_FACTOR
        extra["lox_rate_factor"] = bounded_normal(rng, *bounds)
        t0 = base.lox_slow_fill_end_s + START_MARGIN_S
        start = float(rng.uniform(t0, t0 + 0.5 * (base.lox_fill_end_s - t0)))
    return dataclasses.replace(
        base, class_id=int(f.id), anomaly_start_s=start, anomaly_end_s=end, **extra
    )


def _instrument_window(
    f: catalog.NovelFault, rng: np.random.Generator, base: TrialSettings
) -> tuple[float, float]:
    """(start, end) s of an instrument fault, placed where it can show: a broken or stuck
    switch before its valve's last stroke of the fault-free run (a switch whose valve never
    moves again cannot be told wrong), a chattering one over a span where it is made (an
    open switch: around one of the valve's openings), a telemetry dropout anywhere."""
    mode = NovelMode(f.mode)
    if f.valve is None:  # the valve telemetry dropout
        duration = bounded_normal(rng, *NOVEL_VALVE_DROPOUT_DURATION_S)
        start = float(rng.uniform(START_MARGIN_S, catalog.DURATION - START_MARGIN_S - duration))
        return start, start + duration
    kinds = ("open", "crack") if f.switch == catalog.Switch.OPEN else ("close", "reseat")
    strokes = [t for t, v, k in fault_free_events(base) if v == f.valve and k in kinds]
    if mode is NovelMode.SWITCH_CHATTER:
        duration = bounded_normal(rng, *NOVEL_CHATTER_DURATION_S)
        if f.switch == catalog.Switch.OPEN and strokes:
            t_open = strokes[int(rng.integers(len(strokes)))]
            start = t_open - float(rng.uniform(0.0, 0.5)) * duration
        else:
            start = float(rng.uniform(0.0, catalog.DURATION - duration))
        start = float(np.clip(start, START_MARGIN_S, catalog.DURATION - START_MARGIN_S - duration))
        return start, start + duration
    last = max(strokes) if strokes else catalog.DURATION
    return float(
        rng.uniform(START_MARGIN_S, max(last - 1.0, START_MARGIN_S + 1.0))
    ), catalog.DURATION


def _sample_settings(
    class_id: int, seed: int, leak_bounds: str, design: PlantDesign | None
) -> TrialSettings:
    if catalog.is_novel(class_id):  # (nominal_settings checks the seed)
        return _sample_novel(catalog.novel_by_id(class_id), seed, design)
    cls = catalog.class_by_id(class_id)
    base = nominal_settings(seed, design)
    if cls.mode is FailureMode.NOMINAL:
        return base
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 1, int(class_id)]))
    comp = cls.component
    assert comp is not None
    if cls.duration is Duration.SHORT:
        duration = bounded_normal(rng, *SHORT_DURATION_S)
    elif cls.duration is Duration.MEDIUM:
        duration = bounded_normal(rng, *MEDIUM_DURATION_S)
    else:
        duration = math.nan
    # Leak and lockup-failure starts do not depend on the valve events: skip that run.
    uses_events = cls.mode not in (FailureMode.INTERNAL_LEAKAGE, FailureMode.LOCKUP_FAILURE)
    events = fault_free_events(base) if uses_events else []
    start = _draw_start(rng, cls, events, 0.0 if math.isnan(duration) else duration)
    end = catalog.DURATION if cls.duration is Duration.TO_END else start + duration
    extra: dict[str, float] = {}
    width = base.lrv_crack_pa - base.lrv_reseat_pa
    mode = cls.mode
    if mode is FailureMode.FAIL_OPEN:
        extra["fail_open_fraction"] = bounded_normal(rng, *FAIL_OPEN_FRACTION[comp])
    elif mode is FailureMode.SLOW_OPENING:
        extra["slow_opening_delay_s"] = bounded_normal(rng, *SLOW_OPENING_DELAY_S[comp])
    elif mode is FailureMode.SLOW_CLOSING:
        extra["slow_closing_delay_s"] = bounded_normal(rng, *SLOW_CLOSING_DELAY_S[comp])
    elif mode is FailureMode.INTERNAL_LEAKAGE:
        bounds = generator_leak_log10_bounds(comp, start, leak_bounds)
        extra["leak_area_fraction"] = 10.0 ** bounded_normal(rng, *bounds)
    elif mode is FailureMode.HIGH_CRACK:
        extra["lrv_anomalous_crack_pa"] = base.lrv_crack_pa + width * bounded_normal(
            rng, *HIGH_CRACK_SHIFT
        )
    elif mode is FailureMode.LOW_CRACK:
        extra["lrv_anomalous_crack_pa"] = base.lrv_crack_pa - width * bounded_normal(
            rng, *LOW_CRACK_SHIFT
        )
    elif mode is FailureMode.HIGH_RESEAT:
        extra["lrv_anomalous_reseat_pa"] = base.lrv_reseat_pa + width * bounded_normal(
            rng, *HIGH_RESEAT_SHIFT
        )
    elif mode is FailureMode.LOW_RESEAT:
        extra["lrv_anomalous_reseat_pa"] = base.lrv_reseat_pa - width * bounded_normal(
            rng, *LOW_RESEAT_SHIFT
        )
    return dataclasses.replace(
        base, class_id=int(class_id), anomaly_start_s=start, anomaly_end_s=end, **extra
    )
