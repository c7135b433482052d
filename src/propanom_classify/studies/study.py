"""The product-mode study: detector, alarm, paired labels, model, and the operator's numbers.

``propanom-study --out runs/study`` (each step cached in OUT):

1. ``build``: twin trials with their counterfactuals (:mod:`study_data`) for training
   (``train/``) and held-out nominal runs for calibrating the alarm (``calib/``).
2. ``detector``: the product detector (per-channel cutoffs; the 7 sensors and the LRV's
   crack/reseat shifts) fitted on the training split's nominal runs, by the same recipe the
   shipped monitor refits from (:func:`monitor.fitted_detector`).
3. ``alarm``: the alarm threshold calibrated on the calibration runs to a per-run budget.
4. ``relabel``: paired labels (flagged in the run and not in its counterfactual, connected
   to the injected window), with the paper's rule beside it for the report.
5. ``train``: the LSTM on the paired labels, window sampler, sensors + valve features.
6. ``card``: models/propanom-monitor.json (with ``--ship``).
Evaluation on fresh seeds is :mod:`propanom_classify.studies.operator_eval`.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from propanom_classify._cli import Parser, run_main
from propanom_classify.monitor import ALL_INPUTS, Monitor, fitted_detector, hold_last_good
from propanom_classify.studies import study_data
from propanom_detect.alarm import AlarmRule, calibrate, run_scores
from propanom_detect.redlines import BandRedlines
from propanom_detect.relabel import relabel, relabel_paired
from propanom_detect.sensor_checks import SensorChecks
from propanom_sim import catalog
from propanom_sim.data.dataset import Dataset
from propanom_sim.twin.valve_features import fit_shift_bounds, fit_slope_bounds

DETECTOR_CHANNELS: tuple[str, ...] = catalog.CHANNELS
DETECTOR_SETTINGS = {"cutoff": "per-channel", "cutoff_folds": 5}
#: Per-run nominal alarm budget each of the product's two calibrated rules (the detector's
#: and the classifier's) is calibrated to; the whole alarm's target is <= 2 % of nominal runs.
#: At 1 % each (the first shipped cards), fresh nominal runs alarmed 1.0-2.5 % of the time
#: (seeds 38917, 52871, 64219, 71377 and a tuning set: 2000 runs, 1.7 %): a rule
#: calibrated to 1 % of 400 runs spent up to 1.3 % of fresh ones (seed 71377), the valve
#: checks add about 0.3 % (nominal LRV partial strokes) and the overlaps are small.
ALARM_BUDGET = 0.005
#: The paper mode's budget for its one rule (its detector).
PAPER_ALARM_BUDGET = 0.01
PERSISTENCE = 3
#: The whole operator alarm's per-run budget on the calibration runs once the band check
#: joins it: the band gets what the other parts leave (if they leave nothing, its margin is
#: the smallest at which it alarms no further calibration run). Below the 2 % target by as
#: much as a rule calibrated on 400 runs overspends on fresh ones (ALARM_BUDGET).
BAND_BUDGET = 0.0125
#: The channels of the band check: those whose nominal trajectory the loading schedule sets
#: (the LO2 level and the ullage gas temperature that follows it), so that a run outside the
#: nominal family's envelope at the same sample is off-nominal. The Tower, Bottle and ullage
#: pressures are held in bands by bang-bang control, and the Tower and Bottle temperatures
#: follow their gas: where a refill falls moves them by most of their band from run to run,
#: so their per-sample envelope has heavy tails (on 300 nominal runs of seeds
#: 3100000-3100299, 9 runs went beyond the calibration runs' largest excess on the Tower and
#: Bottle channels, up to 1.6 times it; none on these two). The detector and the valve
#: checks watch the controlled pressures.
BAND_CHANNELS: tuple[str, ...] = ("ullage_temperature", "lox_level")
#: The band redline's file, beside the card.
BAND_FILE = "propanom-monitor-band.npz"


def nominal_train_seeds(ds: Dataset) -> list[int]:
    return [int(ds.trials[i]["seed"]) for i in ds.split["train"] if ds.trials[i]["class_id"] == 0]


def detector_recipe(ds: Dataset) -> dict:
    return {
        "settings": DETECTOR_SETTINGS,
        "channels": list(DETECTOR_CHANNELS),
        "nominal_seeds": nominal_train_seeds(ds),
    }


def flags(monitor: Monitor, x: np.ndarray, chunk: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """(M, T) offline flags for labels: the detector's final F_ovr > 1, and a valve limit
    exceeded (all False without valve limits)."""
    det = monitor.detector
    cols = [ALL_INPUTS.index(c) for c in det.channels]
    detected = np.empty(x.shape[:2], dtype=bool)
    limited = np.zeros(x.shape[:2], dtype=bool)
    for lo in range(0, x.shape[0], chunk):
        xb = np.asarray(x[lo : lo + chunk], dtype=np.float64)
        detected[lo : lo + chunk] = det.fractions(xb[..., cols]).overall > 1.0
        if monitor.shift_bounds is not None:
            limited[lo : lo + chunk] = monitor.limit_fractions(xb).max(axis=-1) > 1.0
    return detected, limited


def paired_labels(monitor: Monitor, ds: Dataset) -> tuple[np.ndarray, np.ndarray]:
    """(paired labels, the run's flags) of ``ds``: flagged in the run and not in its
    counterfactual, *by the same check*, in runs connected to the injected window.

    Pairing each check with itself matters: the per-channel detector flags about one nominal
    sample in ten somewhere, so a counterfactual flagged by the detector must not cancel a
    sample the run's valve telemetry flags (which never happens without the fault).
    """
    s_idx, e_idx = study_data.window_indices(ds)
    det_run, lim_run = flags(monitor, ds.inputs("sensors+valves"))
    det_cf, lim_cf = flags(monitor, study_data.counterfactual_inputs(ds))
    excess = (det_run & ~det_cf) | (lim_run & ~lim_cf)
    nothing = np.zeros_like(excess)
    labels = relabel_paired(ds.class_ids, excess, nothing, s_idx, e_idx)
    return labels, det_run | lim_run


def valve_limits(ds: Dataset) -> tuple[list, list]:
    """The LRV crack/reseat shift limits and the isolated-volume slope limits (per isolation
    age), both from the training split's nominal runs (read once)."""
    idx = [i for i in ds.split["train"] if ds.trials[i]["class_id"] == 0]
    nominal = np.asarray(ds.valve_features[np.sort(idx)])
    return fit_shift_bounds(nominal), fit_slope_bounds(nominal)


def run(args: argparse.Namespace) -> dict:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "study.json"
    log = json.loads(log_path.read_text()) if log_path.is_file() else {}

    def save() -> None:
        log_path.write_text(json.dumps(log, indent=1))

    train_dir, calib_dir = out / "train", out / "calib"
    if not (train_dir / "dataset.json").is_file():
        t = time.time()
        plan = study_data.class_plan(args.trials, args.seed, nominal_weight=args.nominal_weight)
        study_data.build(train_dir, plan, workers=args.workers)
        log["build_train_s"] = time.time() - t
    if not (calib_dir / "dataset.json").is_file():
        t = time.time()
        plan = study_data.class_plan(args.calib_trials, args.calib_seed, classes=[0])
        study_data.build(calib_dir, plan, workers=args.workers)
        log["build_calib_s"] = time.time() - t
    ds = Dataset.open(train_dir)
    calib = Dataset.open(calib_dir)

    t = time.time()
    recipe = detector_recipe(ds)
    det = fitted_detector(recipe)
    log.setdefault("detector_s", time.time() - t)
    log["detector"] = {"n_nominal": len(recipe["nominal_seeds"]), **DETECTOR_SETTINGS}

    # The alarm: calibrated on nominal runs the detector never saw.
    from propanom_classify.modelfile import load_model

    placeholder = load_model(args.model) if args.model else None
    xc = calib.inputs("sensors+valves")
    bounds, log["slope_bounds"] = valve_limits(ds)
    log["shift_bounds"] = bounds
    probe = Monitor(
        _Dummy() if placeholder is None else placeholder,
        det,
        _rule(1.0),
        shift_bounds=bounds,
        slope_bounds=log["slope_bounds"],
    )
    fc = probe.causal_fraction(np.asarray(xc[:], dtype=np.float64))
    rule = calibrate(fc, ALARM_BUDGET, PERSISTENCE)
    log["alarm"] = rule.to_dict()
    save()

    if ds.labels_relabeled is None or args.relabel:
        t = time.time()
        paired, flagged = paired_labels(probe, ds)
        paper = relabel(ds.class_ids, flagged, study_data.window_indices(ds)[0])
        ds.set_labels("relabeled", paired)
        np.save(out / "labels_paper_rule.npy", paper)
        log["relabel_s"] = time.time() - t
        log["relabel"] = _label_report(ds.class_ids, paired, paper)
        save()
    return log


def calibrate_classifier(model, calib: Dataset) -> dict:
    """The classifier's alarm rule, calibrated on the calibration runs to the budget."""
    return classifier_rule(model, calib.inputs(model.input_set)).to_dict()


def classifier_rule(model, x) -> AlarmRule:
    """The classifier's alarm rule calibrated to the budget on nominal runs ``x (M, T, the
    model's inputs)`` (an array, or a dataset's lazy inputs: read 32 runs at a time)."""
    from propanom_classify.monitor import classifier_score

    scores = np.concatenate(
        [classifier_score(model.predict_proba(x[i : i + 32])) for i in range(0, len(x), 32)]
    )
    return calibrate(scores, ALARM_BUDGET, PERSISTENCE)


def write_card(
    path: Path,
    model_file: str,
    recipe: dict,
    alarm: dict,
    *,
    shift_bounds: list | None,
    slope_bounds: list | None = None,
    classifier_alarm: dict | None,
    made_by: str,
    debounce: int = 3,
) -> Path:
    """A monitor card: model file (relative to the card), detector recipe, alarm rules."""
    card = {
        "format": "propanom-monitor",
        "made_by": made_by,
        "model": model_file,
        "detector": recipe,
        "alarm": alarm,
        "debounce": int(debounce),
    }
    if shift_bounds is not None:
        card["shift_bounds"] = shift_bounds
    if slope_bounds is not None:
        card["slope_bounds"] = slope_bounds
    if classifier_alarm is not None:
        card["classifier_alarm"] = classifier_alarm
    path.write_text(json.dumps(card, indent=1) + "\n")
    return path


def fit_sensor_checks(ds: Dataset, calib: Dataset, n_faults: int = 720) -> SensorChecks:
    """Sensor checks fitted on the detector's nominal training runs, calibrated on the
    calibration set's nominal runs and ``n_faults`` trained-fault runs of the training split
    (the first by index), so valve faults rarely trip them."""
    train = np.sort(ds.split["train"])
    nominal = [i for i in train if ds.trials[i]["class_id"] == 0]
    faults = [i for i in train if ds.trials[i]["class_id"] != 0][:n_faults]
    checks = SensorChecks().fit(np.asarray(ds.sensors[nominal]), catalog.CHANNELS)
    return checks.calibrate(np.concatenate([np.asarray(calib.sensors), ds.sensors[faults]]))


def add_sensor_checks(card: Path, checks: SensorChecks, made_by: str) -> Path:
    """Write ``checks`` into the monitor card ``card`` (the rest of it unchanged)."""
    c = json.loads(card.read_text())
    c["sensor_checks"] = checks.to_dict()
    c["sensor_checks_made_by"] = made_by
    card.write_text(json.dumps(c, indent=1) + "\n")
    return card


def _assessed(monitor: Monitor, x, chunk: int = 32) -> list:
    """The monitor's Assessment of each run ``x (M, T, len(ALL_INPUTS))``, in chunks."""
    out = []
    for lo in range(0, len(x), chunk):
        xb = np.asarray(x[lo : lo + chunk], dtype=np.float64)
        out.extend(monitor.assess_inputs(["run"] * len(xb), xb))
    return out


def monitor_alarmed(monitor: Monitor, x, chunk: int = 32) -> np.ndarray:
    """(M,) bool: the runs ``x (M, T, len(ALL_INPUTS))`` the monitor alarms on, any part."""
    return np.array([bool(a.alarm[-1]) for a in _assessed(monitor, x, chunk)], dtype=bool)


def fit_band(
    monitor: Monitor,
    ds: Dataset,
    calib: Dataset,
    budget: float = BAND_BUDGET,
    channels: Sequence[str] = BAND_CHANNELS,
) -> BandRedlines:
    """The band redline on ``channels`` for ``monitor`` (which has none yet): the per-sample
    min/max of the detector's nominal training runs, its margin the smallest >= 0 at which
    the whole alarm, the monitor's parts and the band together, alarms at most ``budget`` of
    the calibration runs (exactly, on them: the band gets what the other parts leave; if they
    spend more than ``budget`` already, the smallest at which the band alarms none of the
    runs they leave quiet).
    """
    train = np.sort(ds.split["train"])
    nominal = [i for i in train if ds.trials[i]["class_id"] == 0]
    cols = [catalog.CHANNELS.index(c) for c in channels]
    xc = np.asarray(calib.inputs("sensors+valves")[:], dtype=np.float64)
    return fit_band_arrays(
        monitor, np.asarray(ds.sensors[nominal])[..., cols], xc, channels, budget
    )


def fit_band_arrays(
    monitor: Monitor,
    nominal: np.ndarray,
    xc: np.ndarray,
    channels: Sequence[str],
    budget: float = BAND_BUDGET,
) -> BandRedlines:
    """:func:`fit_band` on arrays: ``nominal (N, T, len(channels))`` the nominal family's
    band channels, ``xc (M, T, len(ALL_INPUTS))`` the calibration runs' inputs."""
    if monitor.band is not None:
        raise ValueError("the monitor has a band redline already: fit on one without it")
    cols = [catalog.CHANNELS.index(c) for c in channels]
    band = BandRedlines(persistence=1).fit(np.asarray(nominal), list(channels))
    runs = _assessed(monitor, xc)
    alarmed = np.array([bool(a.alarm[-1]) for a in runs], dtype=bool)
    f = np.stack([a.overall for a in runs])  # the causal fraction (no band yet)
    e = band.excess(hold_last_good(xc)[..., cols]).max(axis=-1)
    # A run the other parts leave quiet alarms once the band's excess tops the margin on
    # every sample of a persistence window where the rest of the alarm fraction is below 1.
    critical = run_scores(np.where(f > 1.0, np.inf, e), monitor.rule.persistence)
    critical[alarmed] = np.inf
    # The runs the budget allows; if the other parts spend more, the band adds none.
    allowed = max(int(np.floor(budget * len(xc) + 1e-9)), int(alarmed.sum()))
    ranked = np.sort(critical)[::-1]
    band.margin = max(0.0, float(ranked[allowed])) if allowed < len(ranked) else 0.0
    achieved = float(monitor_alarmed(monitor.replace(band=band), xc).mean())
    band.calibration_ = AlarmRule(
        threshold=1.0 + band.margin,
        persistence=monitor.rule.persistence,
        target_run_rate=float(budget),
        n_calibration_runs=len(xc),
        calibration_run_rate=achieved,
    )
    return band


def add_band(card: Path, band: BandRedlines, made_by: str) -> Path:
    """Write ``band`` beside the monitor card ``card`` and name it there."""
    c = json.loads(card.read_text())
    band.save(card.parent / BAND_FILE)
    c["band"] = {"file": BAND_FILE, "made_by": made_by}
    card.write_text(json.dumps(c, indent=1) + "\n")
    return card


def model_card(models: Path, card: Path, log: dict, header: dict) -> Path:
    """models/propanom-monitor.md: what the shipped monitor is and the commands that made it."""
    t = header["training"]
    m = header["metrics"]
    a, c = log["alarm"], log["classifier_alarm"]
    text = f"""# propanom-monitor: the shipped monitor

`{card.name}` (the card) and `propanom-monitor-lstm.pt` (its LSTM), made by

```bash
propanom-study --out runs/study          # twin data with counterfactuals, detector, alarm, labels
{header["command"]}
{json.loads(card.read_text())["made_by"]}
propanom-study --out runs/study --sensor-checks {card}    # the sensor validation checks
propanom-study --out runs/study --band {card}    # the band check ({BAND_FILE})
```

- Data: {t["n_train_trials"] + t["n_val_trials"]} of the study's 4200 twin trials (study seed 1301,
  150 per anomaly class, 600 nominal) for training and validation ({t["n_train_trials"]} /
  {t["n_val_trials"]}); 400 further nominal runs (seed 4242) for the alarm calibration only.
- Labels: paired with each trial's fault-free twin (docs/monitor.md, "Labels").
- Inputs: the {len(catalog.CHANNELS)} sensor channels and the \
{len(header["inputs"]) - len(catalog.CHANNELS)} valve-telemetry features; valve limit checks
  on them (isolated-volume slopes and LRV shifts against the nominal family's range).
- Training: {t["config"]["sampler"]} sampler, {t["config"]["windows_per_epoch"]} windows per epoch,
  batch {t["config"]["batch_size"]}, lr {t["config"]["lr"]}, {t["config"]["precision"]};
  best epoch {m["best_epoch"]} by validation macro F1, reached after {t["seconds"] / 60:.0f} min
  on this 2-core CPU ({m["val_macro_f1"]:.3f} over all 25 classes, against the paired labels).
- Detector: per-channel cutoffs on the 7 sensors, refitted from the card's 480 nominal seeds
  on first use. Alarm: detector threshold {a["threshold"]:.1f}, classifier threshold
  {c["threshold"]:.3f} (on 2 (1 - P(nominal))), persistence {a["persistence"]} samples, each
  calibrated to {100 * a["target_run_rate"]:g} % of the calibration runs. Band check (added
  by `--band`): {" and ".join(BAND_CHANNELS)} against the per-sample min/max of the same
  nominal runs, its margin the smallest at which the whole alarm stays within
  {100 * BAND_BUDGET:g} % of the calibration runs (or adds none to what the other parts spend).

Figures on fresh seeds, per class, beside the paper's mode: docs/monitor.md, "Results".
"""
    path = models / "propanom-monitor.md"
    path.write_text(text)
    return path


def paper_card(out: Path, ds: Dataset, calib: Dataset, model_file: Path) -> Path:
    """The paper's mode as a monitor: its 7 channels and max cutoffs, the given model, the
    alarm calibrated to the same budget; no valve telemetry, no classifier alarm."""
    recipe = {
        "settings": {"cutoff": "max", "cutoff_folds": 5},
        "channels": list(catalog.CHANNELS),
        "nominal_seeds": nominal_train_seeds(ds),
    }
    det = fitted_detector(recipe)
    probe = Monitor(_Dummy(), det, _rule(1.0))
    fc = probe.causal_fraction(np.asarray(calib.inputs("sensors+valves")[:], dtype=np.float64))
    alarm = calibrate(fc, PAPER_ALARM_BUDGET, PERSISTENCE).to_dict()
    rel = Path(_relative(model_file, out.parent))
    return write_card(
        out,
        str(rel),
        recipe,
        alarm,
        shift_bounds=None,
        classifier_alarm=None,
        made_by=f"propanom-study --model {model_file} --paper-card {out}",
    )


def _relative(path: Path, start: Path) -> str:
    import os

    return os.path.relpath(Path(path).resolve(), Path(start).resolve())


def _label_report(class_ids, paired, paper) -> list[dict]:
    rows = []
    for c in range(1, catalog.N_CLASSES):
        m = class_ids == c
        n_paper = int((paper[m] == c).sum())
        n_paired = int((paired[m] == c).sum())
        rows.append(
            {
                "class_id": c,
                "name": catalog.CLASSES[c],
                "trials": int(m.sum()),
                "paper_rule_samples": n_paper,
                "paired_samples": n_paired,
                "nominal_outlier_share": (n_paper - n_paired) / n_paper if n_paper else 0.0,
                "trials_without_labels": float(np.mean((paired[m] == c).sum(1) == 0)),
            }
        )
    return rows


def _rule(threshold: float):
    from propanom_detect.alarm import AlarmRule

    return AlarmRule(threshold=threshold, persistence=PERSISTENCE)


class _Dummy:
    """Stands in for the classifier where only the alarm path is used."""

    inputs = catalog.CHANNELS


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="propanom-study", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--trials", type=int, default=4200)
    p.add_argument("--nominal-weight", type=int, default=4)
    p.add_argument("--seed", type=int, default=1301)
    p.add_argument("--calib-trials", type=int, default=400)
    p.add_argument("--calib-seed", type=int, default=4242)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--model", default=None)
    p.add_argument("--relabel", action="store_true")
    p.add_argument(
        "--ship",
        metavar="MODELS_DIR",
        help="with --model: copy the model beside a card propanom-monitor.json in MODELS_DIR",
    )
    p.add_argument(
        "--debounce",
        type=int,
        default=3,
        help="samples the classifier must name the same class before it is reported "
        "(choose it on the validation split; the shipped card's was)",
    )
    p.add_argument(
        "--sensor-checks",
        metavar="CARD",
        help="fit the sensor validation checks on the built study's datasets and write them "
        "into the monitor card CARD",
    )
    p.add_argument(
        "--band",
        metavar="CARD",
        help="fit the sensors' band redline on the built study's datasets, calibrate it with "
        "the rest of CARD's alarm (after --sensor-checks) and write it beside CARD",
    )
    p.add_argument(
        "--band-budget",
        type=float,
        default=BAND_BUDGET,
        help="with --band: the whole alarm's per-run budget on the calibration runs "
        "(default %(default)s)",
    )
    p.add_argument(
        "--paper-card",
        metavar="CARD",
        help="also write the paper-mode monitor card CARD (for --model, the paper-mode model)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_main("propanom-study", lambda: _main(args))


def _main(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if args.sensor_checks:  # from the study's datasets alone (built by a run without it)
        ds, calib = Dataset.open(out / "train"), Dataset.open(out / "calib")
        made_by = f"propanom-study --out {args.out} --sensor-checks {args.sensor_checks}"
        card = add_sensor_checks(Path(args.sensor_checks), fit_sensor_checks(ds, calib), made_by)
        print(f"wrote the sensor checks into {card}")
        return 0
    if args.band:
        from propanom_classify.monitor import load_monitor

        ds, calib = Dataset.open(out / "train"), Dataset.open(out / "calib")
        monitor = load_monitor(args.band).replace(band=None)  # a band is refitted from scratch
        band = fit_band(monitor, ds, calib, args.band_budget)
        made_by = (
            f"propanom-study --out {args.out} --band {args.band} --band-budget {args.band_budget}"
        )
        card = add_band(Path(args.band), band, made_by)
        cal = band.calibration_
        print(
            f"wrote the band redline beside {card}: margin {band.margin:.4f} of the per-sample "
            f"range; the whole alarm on {cal.n_calibration_runs} calibration runs: "
            f"{100 * cal.calibration_run_rate:.2f} % (budget {100 * args.band_budget:g} %; "
            "the band adds no run where the other parts spend it already)"
        )
        return 0
    log = run(args)
    ds, calib = Dataset.open(out / "train"), Dataset.open(out / "calib")
    if args.paper_card:
        print(f"wrote {paper_card(Path(args.paper_card), ds, calib, Path(args.model))}")
        return 0
    if args.ship and args.model:
        import shutil

        from propanom_classify.modelfile import load_model

        models = Path(args.ship)
        models.mkdir(parents=True, exist_ok=True)
        name = "propanom-monitor-lstm.pt"
        shutil.copyfile(args.model, models / name)
        log["classifier_alarm"] = calibrate_classifier(load_model(models / name), calib)
        card = write_card(
            models / "propanom-monitor.json",
            name,
            detector_recipe(ds),
            log["alarm"],
            shift_bounds=log["shift_bounds"],
            slope_bounds=log["slope_bounds"],
            classifier_alarm=log["classifier_alarm"],
            made_by=f"propanom-study --out {args.out} --model {args.model} --ship {args.ship}"
            f" --debounce {args.debounce}",
            debounce=args.debounce,
        )
        (out / "study.json").write_text(json.dumps(log, indent=1))
        from propanom_classify.modelfile import read_header

        print(f"wrote {card}, {model_card(models, card, log, read_header(models / name))}")
    print(json.dumps({k: v for k, v in log.items() if k != "relabel"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
