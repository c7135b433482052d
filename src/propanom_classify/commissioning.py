"""Commissioning: the monitor re-based on a vehicle's own nominal runs.

A monitor is built on the twin. A real vehicle is another build of the same hardware: its
valves stroke a few % off design, its flow areas and heat transfer differ, its transducers
have their own calibration. ``commission(runs, monitor)`` identifies the vehicle from 5 to 30
of its nominal runs and re-bases every part of ``monitor`` that depends on it:

1. **Stroke reference** (:func:`~propanom_sim.twin.stroke_reference.fit_stroke_reference`)
   from the runs' limit switches: per valve and stage the median time and a band that holds
   every measured stroke. The vehicle's stroke times follow from it.
2. **Flow areas and transducer offsets** by running the twin on the runs' own operating
   conditions (runs whose TrialInfo records them) until each valve stands open as long as
   on the vehicle, then the mean of each channel's reading minus the twin's
   (:func:`_fit_plant`). :attr:`Monitor.design` is the result.
3. **Everything fitted on a nominal family**, refitted on twin runs of the identified design
   (the card's detector seeds and calibration seeds): the detector, the LRV shift and
   isolated-volume slope limits, the alarm thresholds (the study's budgets), the classifier's
   alarm rule and the band check (its margin calibrated with the rest of the alarm).

The classifier itself and the sensor checks are kept (measured not to need adapting once the
LRV's simmer reads as one: docs/commissioning.md). The runs are kept with the card
(``<card>-runs.npz``), so ``commission(more, monitor=commissioned)`` refits on all of them
and gives the card commissioning on all at once would.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from propanom_classify.errors import CommissioningError
from propanom_classify.monitor import (
    ALL_INPUTS,
    VALVE_COLUMNS,
    Monitor,
    cache_detector,
    run_inputs,
)
from propanom_classify.vehicle_runs import VehicleRun, save_runs
from propanom_sim import catalog
from propanom_sim.catalog import ValveEvent
from propanom_sim.twin.design import DEFAULT_DESIGN, PlantDesign
from propanom_sim.twin.instruments import ValveTelemetry
from propanom_sim.twin.settings import TrialSettings
from propanom_sim.twin.stroke_reference import (
    BAND_MARGIN,
    STAGES,
    StrokeReference,
    fit_stroke_reference,
    identified_design,
)
from propanom_sim.twin.valve_features import stroke_durations

MIN_RUNS, MAX_RUNS = 5, 30
#: Runs the twin is fitted to (flow areas, offsets): the first ones with recorded conditions.
FIT_RUNS = 10
#: Rounds of the flow-area fit (on 10 runs of a vehicle the last moved areas by < 0.1 %).
FIT_ROUNDS = 6
_LRV = catalog.VALVES.index("LRV")
#: A commissioning stroke this far beyond the family's median, in robust sigmas (and at
#: least FAULT_MIN_S), is a faulty stroke: the run is refused.
FAULT_SIGMAS = 12.0
FAULT_MIN_S = 0.02
#: The calibration runs' seeds (as the study's calibration set: 400 nominal runs).
CALIB_TRIALS, CALIB_SEED = 400, 4242


def vehicle_runs(runs: Sequence[Any], channel_map: str | os.PathLike | None = None) -> list:
    """The runs as :class:`VehicleRun`: Trials, VehicleRuns, or bag paths (folders of runs).

    CommissioningError for a run that is not one of those, a run with a fault in it (its
    truth says so), a bag of another plant (channels or valves not the catalog's), and a
    (trial_id, inputs) pair (its valve features were measured already: the limit switches
    they came from are gone).
    """
    if channel_map is not None:
        _check_map(channel_map)
    out: list[VehicleRun] = []
    for run in runs:
        if isinstance(run, VehicleRun):
            out.append(run)
        elif hasattr(run, "sensors") and hasattr(run, "events") and hasattr(run, "settings"):
            if run.class_id != catalog.NOMINAL:
                raise CommissioningError(
                    f"run class{run.class_id:02d}-seed{run.settings.seed} has a fault in it "
                    f"(class {run.class_id}): commission on nominal runs only"
                )
            trial_id = f"class00-seed{run.settings.seed}"
            out.append(
                VehicleRun(trial_id, run.sensors, ValveTelemetry.from_trial(run), run.settings)
            )
        elif isinstance(run, str | os.PathLike):
            out.extend(_bag_runs(Path(run)))
        elif isinstance(run, tuple):
            raise CommissioningError(
                "a (trial_id, inputs) pair has no limit-switch telemetry: commission from "
                "Trials or bags"
            )
        else:
            raise CommissioningError(f"not a run: {type(run).__name__}")
    ids = [r.trial_id for r in out]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise CommissioningError(f"runs given twice: {', '.join(dup)}")
    return out


def _check_map(path: str | os.PathLike) -> None:
    from propanom_sim.bag.channel_map import load_map

    m = load_map(Path(path), "map")
    missing = [c for c in catalog.CHANNELS if c not in {s.channel for s in m.sources}]
    if missing:
        raise CommissioningError(
            f"{path}: the map leaves out {', '.join(missing)}: commissioning needs all "
            f"{len(catalog.CHANNELS)} channels"
        )
    raise CommissioningError(
        f"{path}: mapped bags carry no ValveStates limit switches: commission from bags of "
        "the project's topics (propanom-record), or Trials"
    )


def _bag_runs(path: Path) -> list[VehicleRun]:
    from propanom_sim.bag import bags
    from propanom_sim.errors import BagError

    try:
        decoded = list(bags.read_runs(path))
    except BagError as exc:
        raise CommissioningError(str(exc)) from None
    out = []
    for run in decoded:
        where = f"{path}: trial {run.trial_id!r}"
        if tuple(run.channel_names) != catalog.CHANNELS or (
            run.valve_names and tuple(run.valve_names) != catalog.VALVES
        ):
            raise CommissioningError(
                f"{where}: another plant's bag (channels {list(run.channel_names)}, valves "
                f"{list(run.valve_names)}; this plant's are {list(catalog.CHANNELS)} and "
                f"{list(catalog.VALVES)})"
            )
        if run.valve_telemetry is None:
            raise CommissioningError(f"{where}: no limit-switch telemetry in its ValveStates")
        if run.class_id not in (None, catalog.NOMINAL) or (
            run.labels is not None and np.any(run.labels != 0)
        ):
            raise CommissioningError(f"{where}: has a fault in it (class {run.class_id})")
        out.append(VehicleRun(run.trial_id, run.sensors, run.valve_telemetry, _settings_of(run)))
    return out


def _settings_of(run) -> TrialSettings | None:
    """The run's TrialSettings from its TrialInfo's settings, None where they are not whole."""
    from propanom_sim.bag.telemetry import settings_of_pairs

    if run.info is None or not run.info.settings:
        return None
    try:
        return TrialSettings.from_dict(settings_of_pairs(run.info.settings))
    except (ValueError, TypeError):
        return None


# ---------------------------------------------------------------------- identification
def _stage_outliers(runs: Sequence[VehicleRun], durations: np.ndarray) -> None:
    """CommissioningError naming the first run (and its valve and stage) with a stroke far
    outside the family, from the runs' :func:`stroke_durations`."""
    n_stages = len(STAGES)  # stroke stages only: a partial stroke's length is its relief's
    limits = {}
    for v in range(durations.shape[0]):
        for j in range(n_stages):
            family = np.concatenate(durations[v, j])
            if family.size < 5:
                continue
            med = float(np.median(family))
            sigma = 1.4826 * float(np.median(np.abs(family - med)))
            limits[v, j] = med, med + max(FAULT_SIGMAS * sigma, FAULT_MIN_S)
    for r, run in enumerate(runs):
        for (v, j), (med, limit) in limits.items():
            d = durations[v, j][r]
            if d.size and d.max() > limit:
                raise CommissioningError(
                    f"run {run.trial_id}: {catalog.VALVES[v]} {STAGES[j].replace('_', ' ')} "
                    f"took {1e3 * d.max():.0f} ms, the other runs' median {1e3 * med:.0f} ms: "
                    "a run with a fault in it; commission on nominal runs only"
                )


def open_times(telemetry: ValveTelemetry) -> np.ndarray:
    """(5,) total time (s) each valve stood open in a run, from its instruments: command open
    to command close for the SOVs, seat switch break to make for the LRV (self-actuated)."""
    total = np.zeros(len(catalog.VALVES))
    start: dict[int, float] = {}
    for t, v, k in zip(
        telemetry.event_time, telemetry.event_valve, telemetry.event_kind, strict=True
    ):
        v, k = int(v), int(k)
        opens, closes = (
            (ValveEvent.CLOSED_SWITCH_BREAK, ValveEvent.CLOSED_SWITCH_MAKE)
            if v == _LRV
            else (ValveEvent.COMMAND_OPEN, ValveEvent.COMMAND_CLOSE)
        )
        if k == opens:
            start[v] = float(t)
        elif k == closes and v in start:
            total[v] += float(t) - start.pop(v)
    return total


def _fit_plant(runs: Sequence[VehicleRun], base: PlantDesign) -> tuple[PlantDesign, dict]:
    """``base`` with the flow areas and the transducer offsets of the runs' vehicle; ``base``
    unchanged where no run records its operating conditions.

    Flow areas: the bang-bang controller holds each volume in its band, so how long a valve
    stands open over a run is the time its flow takes to refill the band (inversely as its
    area, for the same conditions). The twin is run on the runs' own conditions and each
    valve's area scaled by twin / vehicle open time until they agree (:data:`FIT_ROUNDS`).
    SOV-PT1 and SOV-PT2 always open together: only their sum shows, and it is split as in
    ``base``. Offsets: the mean of each channel's reading minus the twin's. Heat transfer
    is not identified (a least-squares fit on the temperatures missed the Tower's by 3x:
    docs/commissioning.md) and stays ``base``'s.
    """
    from propanom_sim.twin.simulate import simulate

    known = [r for r in runs if r.settings is not None][:FIT_RUNS]
    if not known:
        return base, {"fitted_runs": 0}
    t0 = time.time()
    measured = sum(open_times(r.telemetry) for r in known)
    cda = np.asarray(base.valve_cda_m2, dtype=np.float64)
    pt = [catalog.VALVES.index("SOV-PT1"), catalog.VALVES.index("SOV-PT2")]
    plain = replace(
        base, sensor_gain=DEFAULT_DESIGN.sensor_gain, sensor_offset=DEFAULT_DESIGN.sensor_offset
    )
    for _ in range(FIT_ROUNDS):
        design = replace(plain, valve_cda_m2=tuple(float(a) for a in cda))
        twins = [simulate(replace(r.settings, design=design), noise=False) for r in known]
        twin = sum(open_times(ValveTelemetry.from_trial(t)) for t in twins)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(measured > 0, twin / measured, 1.0)
        ratio[pt] = twin[pt].sum() / measured[pt].sum() if measured[pt].sum() > 0 else 1.0
        cda = cda * ratio
    design = replace(plain, valve_cda_m2=tuple(float(a) for a in cda))
    sim = np.stack(
        [simulate(replace(r.settings, design=design), noise=False).sensors for r in known]
    )
    recorded = np.stack([r.sensors for r in known])
    good = np.isfinite(recorded)
    offset = tuple(
        float(np.mean((recorded[..., c] - sim[..., c])[good[..., c]]))
        for c in range(len(catalog.CHANNELS))
    )
    info = {
        "fitted_runs": len(known),
        "last_round_change": float(np.abs(ratio - 1.0).max()),
        "seconds": round(time.time() - t0, 1),
    }
    return replace(design, sensor_offset=offset, sensor_gain=base.sensor_gain), info


def identify(
    runs: Sequence[VehicleRun], durations: np.ndarray | None = None
) -> tuple[PlantDesign, StrokeReference, dict]:
    """The vehicle's design and stroke reference from its nominal runs (and their
    :func:`stroke_durations`, when measured already)."""
    if durations is None:
        durations = stroke_durations((r.telemetry, r.sensors) for r in runs)
    reference = fit_stroke_reference(durations)
    design, info = _fit_plant(runs, identified_design(reference))
    return design, reference, info


# ---------------------------------------------------------------------- re-basing
def commission(
    runs: Sequence[Any],
    monitor: Monitor | None = None,
    *,
    channel_map: str | os.PathLike | None = None,
    calib_trials: int = CALIB_TRIALS,
    say=print,
) -> Monitor:
    """``monitor`` (default: the shipped one) commissioned on the vehicle's nominal ``runs``
    (5 to 30 in all: Trials or bags; with a commissioned ``monitor``, its runs and these).

    ``calib_trials``: the twin runs of the identified design the alarm thresholds are
    calibrated on (the study's 400 by default; fewer only for tests)."""
    from propanom_classify.monitor import load_monitor

    base = monitor if monitor is not None else load_monitor(say=say)
    new = vehicle_runs(runs, channel_map)
    stored = list(getattr(base, "commissioning_runs", None) or [])
    known = {r.trial_id for r in stored}
    again = [r.trial_id for r in new if r.trial_id in known]
    if again:
        raise CommissioningError(f"runs the monitor was commissioned on already: {again}")
    all_runs = stored + new
    if not MIN_RUNS <= len(all_runs) <= MAX_RUNS:
        raise CommissioningError(
            f"commissioning needs {MIN_RUNS} to {MAX_RUNS} nominal runs, got {len(all_runs)}"
        )
    for r in all_runs:
        if r.sensors.shape != (catalog.N_SAMPLES, len(catalog.CHANNELS)):
            raise CommissioningError(
                f"run {r.trial_id}: {r.sensors.shape[0]} samples of {r.sensors.shape[1]} "
                f"channels; a whole run is {catalog.N_SAMPLES} x {len(catalog.CHANNELS)}"
            )
    t0 = time.time()
    durations = stroke_durations((r.telemetry, r.sensors) for r in all_runs)
    _stage_outliers(all_runs, durations)
    design, reference, fit_info = identify(all_runs, durations)
    say(f"identified the vehicle on {len(all_runs)} runs in {time.time() - t0:.0f} s")
    out = rebase(base, design, reference, calib_trials=calib_trials, say=say)
    out.commissioning_runs = all_runs
    before = base.card.get("commissioning", {})
    out.card["made_by"] = f"commission() of {len(all_runs)} nominal runs (see commissioning)"
    out.card["commissioning"] = {
        "runs": [r.trial_id for r in all_runs],
        "base_made_by": before.get("base_made_by", base.card.get("made_by")),
        "twin_fit": fit_info,
        "seconds": round(time.time() - t0, 1),
    }
    return out


def rebase(
    base: Monitor,
    design: PlantDesign,
    reference: StrokeReference,
    *,
    calib_trials: int = CALIB_TRIALS,
    say=print,
) -> Monitor:
    """``base`` with every vehicle-dependent part refitted on twin runs of ``design``, the
    valve features measured against ``reference``."""
    from propanom_classify.studies import study
    from propanom_classify.studies.study_data import class_plan
    from propanom_detect.alarm import calibrate
    from propanom_detect.detector import MDistanceDetector
    from propanom_sim.twin.valve_features import fit_shift_bounds, fit_slope_bounds

    recipe = {**base.card.get("detector", {}), "design": design.to_dict()}
    if "nominal_seeds" not in recipe:
        raise CommissioningError("the monitor's card names no detector recipe to refit")
    seeds = [int(s) for s in recipe["nominal_seeds"]]
    t0 = time.time()
    say(f"simulating {len(seeds)} nominal runs of the identified design")
    x_nom = _twin_inputs(seeds, design, reference)
    # The LRV's partial strokes: nominal as long as the family's longest (a simmering relief).
    longest = float(np.max(x_nom[..., ALL_INPUTS.index("lrv_partial_stroke")]))
    reference = replace(
        reference, partial_s=max(reference.partial_s, longest * (1.0 + BAND_MARGIN))
    )
    det_cols = [ALL_INPUTS.index(c) for c in recipe["channels"]]
    detector = MDistanceDetector(**recipe["settings"]).fit(
        x_nom[..., det_cols], channels=recipe["channels"]
    )
    cache_detector(detector, recipe)
    features = x_nom[..., VALVE_COLUMNS]
    shift_bounds, slope_bounds = fit_shift_bounds(features), fit_slope_bounds(features)
    calib_seeds = [s for _, _, s in class_plan(calib_trials, CALIB_SEED, classes=[0])]
    say(f"simulating {len(calib_seeds)} calibration runs ({time.time() - t0:.0f} s so far)")
    x_cal = _twin_inputs(calib_seeds, design, reference)
    probe = base.replace(
        detector=detector,
        rule=study._rule(1.0),
        shift_bounds=shift_bounds,
        slope_bounds=slope_bounds,
        band=None,
        design=design,
        stroke_reference=reference,
        classifier_rule=None,
    )
    rule = calibrate(probe.causal_fraction(x_cal), study.ALARM_BUDGET, study.PERSISTENCE)
    out = probe.replace(rule=rule)
    if base.classifier_rule is not None:
        cols = [ALL_INPUTS.index(c) for c in base.classifier.inputs]
        out = out.replace(classifier_rule=study.classifier_rule(base.classifier, x_cal[..., cols]))
    if base.band is not None:
        band_cols = [catalog.CHANNELS.index(c) for c in base.band.channels_]
        band = study.fit_band_arrays(
            out, x_nom[..., band_cols], x_cal, list(base.band.channels_), study.BAND_BUDGET
        )
        out = out.replace(band=band)
    card = dict(base.card)
    card.pop("detector_file", None)
    card.update(
        detector=recipe,
        alarm=out.rule.to_dict(),
        shift_bounds=shift_bounds,
        slope_bounds=slope_bounds,
        design=design.to_dict(),
        stroke_reference=reference.to_dict(),
    )
    if out.classifier_rule is not None:
        card["classifier_alarm"] = out.classifier_rule.to_dict()
    out = out.replace(card=card)
    say(f"re-based the monitor in {time.time() - t0:.0f} s")
    return out


def _twin_inputs(
    seeds: Sequence[int], design: PlantDesign, reference: StrokeReference
) -> np.ndarray:
    """(N, T, len(ALL_INPUTS)) inputs of the nominal twin runs of ``seeds`` on ``design``."""
    from propanom_sim.twin.settings import nominal_settings
    from propanom_sim.twin.simulate import simulate

    return np.stack(
        [run_inputs(simulate(nominal_settings(int(s), design)), reference)[1] for s in seeds]
    )


# ---------------------------------------------------------------------- cards
def save_card(monitor: Monitor, path: str | os.PathLike[str]) -> Path:
    """Write ``monitor`` as a card at ``path``: the card, its band file and its runs beside
    it, and its model file copied beside it if it is not there. Refuses to overwrite."""
    import shutil

    from propanom_classify.monitor import DEFAULT_CARD

    path = Path(path)
    stem = path.with_suffix("")
    band_file = Path(f"{stem}-band.npz")
    runs_file = Path(f"{stem}-runs.npz")
    for p in (path, band_file, runs_file):
        if p.exists():
            raise CommissioningError(f"{p} exists: commissioning writes a new card, never over one")
    card = dict(monitor.card)
    model = card.get("model")
    source_dir = monitor.card_dir or DEFAULT_CARD.parent
    if model is not None and not (path.parent / model).is_file():
        shutil.copyfile(source_dir / model, path.parent / model)
    if monitor.band is not None:
        monitor.band.save(band_file)
        card["band"] = {**card.get("band", {}), "file": band_file.name}
    runs = getattr(monitor, "commissioning_runs", None) or []
    if runs:
        save_runs(runs, runs_file)
        card.setdefault("commissioning", {})["runs_file"] = runs_file.name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(card, indent=1) + "\n")
    return path


def twin_family_reference(card: str | os.PathLike[str]) -> StrokeReference:
    """The stroke reference of a card's own nominal family: its detector's seeds on the twin."""
    from propanom_sim.twin.settings import nominal_settings
    from propanom_sim.twin.simulate import simulate

    c = json.loads(Path(card).read_text())
    design = PlantDesign.from_dict(c["design"]) if "design" in c else DEFAULT_DESIGN
    trials = (simulate(nominal_settings(int(s), design)) for s in c["detector"]["nominal_seeds"])
    durations = stroke_durations((ValveTelemetry.from_trial(t), t.sensors) for t in trials)
    return fit_stroke_reference(durations, StrokeReference.from_design(design))


# ---------------------------------------------------------------------- the command
def build_parser():
    from propanom_classify._cli import Parser

    p = Parser(
        prog="propanom-commission",
        description="Commission the monitor on a vehicle's nominal runs (bags), writing a card.",
    )
    p.add_argument("bags", nargs="*", help="bag folders of the vehicle's nominal runs")
    p.add_argument("--out", help="the commissioned card to write (CARD.json)")
    p.add_argument("--map", dest="channel_map", help="channel map of bags of other types")
    p.add_argument(
        "--monitor",
        default=None,
        help="the card to commission (default: the shipped one; a commissioned card adds runs)",
    )
    p.add_argument(
        "--twin-family",
        metavar="CARD",
        help="instead: fit CARD's stroke reference on its own nominal twin runs (the detector's "
        "seeds) and write it into CARD (how the shipped card's was made)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from propanom_classify._cli import run_main

    args = build_parser().parse_args(argv)
    return run_main("propanom-commission", lambda: _main(args))


def _main(args) -> int:
    from propanom_classify._cli import UsageError
    from propanom_classify.monitor import load_monitor

    if args.twin_family:
        path = Path(args.twin_family)
        reference = twin_family_reference(path)
        card = json.loads(path.read_text())
        card["stroke_reference"] = reference.to_dict()
        card["stroke_reference_made_by"] = f"propanom-commission --twin-family {path}"
        path.write_text(json.dumps(card, indent=1) + "\n")
        n = len(card["detector"]["nominal_seeds"])
        print(f"wrote the stroke reference of {n} twin runs into {path}")
        return 0
    if not args.bags or not args.out:
        raise UsageError("give the vehicle's bags and --out CARD (or --twin-family CARD)")
    out = Path(args.out)
    if out.exists():
        raise CommissioningError(f"{out} exists: commissioning writes a new card, never over one")
    base = load_monitor(args.monitor)
    monitor = commission(args.bags, base, channel_map=args.channel_map)
    monitor.card["commissioning"]["made_by"] = "propanom-commission " + " ".join(
        [*map(str, args.bags), "--out", str(out)]
        + (["--monitor", str(args.monitor)] if args.monitor else [])
    )
    save_card(monitor, out)
    t_open, t_close = monitor.stroke_reference.stroke_times()
    for v, name in enumerate(catalog.VALVES):
        print(f"{name}: opens in {1e3 * t_open[v]:.1f} ms, closes in {1e3 * t_close[v]:.1f} ms")
    print(f"wrote {out} ({monitor.card['commissioning']['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
