"""propanom-redlines: redlines against propanom's monitor on the same held-out runs.

``propanom-redlines --seed S --out DIR`` simulates four disjoint sets of twin runs from seed
``S`` (none shares a seed with the monitor card's detector):

- ``fit``: nominal runs the redlines are fitted on (``--fit``, as many as the detector's);
- ``calib``: nominal runs each redline's margin is calibrated on, to a per-run budget
  (``--budget``, default :data:`BUDGET`: about the share of fresh nominal runs the shipped
  monitor's whole alarm spends, so that each redline and the monitor alarm as often);
- ``nominal``: fresh nominal runs, the false-alarm rate of every method;
- ``faults``: ``--per-class`` trials of every anomaly class 1..24 and, where the twin has
  them (``catalog.NOVEL``), of every out-of-catalog fault.

Then it scores the redlines (``propanom_detect.redlines``: static, phase, band, band-sd)
and the monitor's operator alarm (``load_monitor(--card)``, ``Monitor.assess_inputs``) on
the same ``nominal`` and ``faults`` runs: per fault, the share of trials alarmed at or
after the fault's start (an alarm before it is a false one: counted as early, not
detected) and the median delay from the start to the alarm; per method, the share of fresh
nominal runs alarmed. For diagnosis it also scores the monitor's parts alone (the detector,
the valve limit checks, the classifier alarm) and each redline together with the valve
limit checks. Writes ``DIR/redlines.md``, ``DIR/redlines.json`` and ``DIR/redlines.png``;
the simulated sets are kept under ``DIR/data/`` and reused by a rerun with the same plan.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from propanom_classify._cli import Parser, json_default, run_main
from propanom_classify.errors import MonitorCardError
from propanom_detect import redlines as rl
from propanom_detect.alarm import AlarmRule, first_true
from propanom_sim import catalog
from propanom_sim.errors import UsageError

#: Seed offsets of the four sets (trial seeds are ``generate.trial_seed(seed + offset, i)``).
SET_OFFSETS = {"faults": 0, "nominal": 1, "calib": 2, "fit": 3}
#: Each redline's default per-run nominal budget on its calibration runs: the shipped
#: monitor's whole alarm (its rules at 0.5 % each, the valve checks, the band and sensor
#: checks) alarms 1.0-1.8 % of fresh nominal runs (docs/monitor.md, seeds 86143 and 58309).
BUDGET = 0.01
#: The monitor and its parts, as scored here.
MONITOR = "propanom"
PARTS = ("detector", "valve checks", "band check", "sensor checks", "classifier alarm")
METHOD_LABELS = {
    "static": "static redlines",
    "phase": "phase redlines",
    "band": "band redlines (min/max)",
    "band-sd": "band redlines (mean ± k sd)",
    MONITOR: "propanom monitor",
}
UNAVAILABLE = -2  # first-alarm code of a run the monitor could not assess
#: The union of the band redlines, the valve limit checks and the sensor checks.
ALL_CHECKS = "band + valve + sensor checks"


#: One row of the table: a trained class (``kind="valve"``, no channel, its valve mode) or an
#: out-of-catalog fault of ``catalog.NOVEL``.
Fault = catalog.NovelFault


def fault_list(novel: bool = True) -> list[Fault]:
    """The 24 anomaly classes, then ``catalog.NOVEL`` (if ``novel``)."""
    out = [
        Fault(c.id, c.name, "valve", None, c.mode.value)
        for c in catalog.ANOMALY_CLASSES
        if c.id != catalog.NOMINAL
    ]
    if novel:
        out.extend(catalog.NOVEL)
    return out


# ---------------------------------------------------------------------- simulation
def plan_sets(
    seed: int, faults: Sequence[Fault], per_class: int, n_nominal: int, n_calib: int, n_fit: int
) -> dict[str, list[tuple[int, int]]]:
    """``{set: [(class_id, trial seed)]}``: the four sets, seeds disjoint across sets."""
    from propanom_sim.batch.generate import trial_seed

    def seeds(name: str, n: int) -> list[int]:
        return [trial_seed(seed + SET_OFFSETS[name], i) for i in range(n)]

    fault_ids = [f.id for f in faults for _ in range(per_class)]
    sets = {
        "faults": list(zip(fault_ids, seeds("faults", len(fault_ids)), strict=True)),
        "nominal": [(0, s) for s in seeds("nominal", n_nominal)],
        "calib": [(0, s) for s in seeds("calib", n_calib)],
        "fit": [(0, s) for s in seeds("fit", n_fit)],
    }
    seen: dict[int, str] = {}
    for name, items in sets.items():
        for _, s in items:
            if s in seen:
                raise ValueError(f"seed {s} is in both the {seen[s]} and the {name} set")
            seen[s] = name
    return sets


def simulate_chunk(items: Sequence[tuple[int, int]], full: bool) -> tuple[np.ndarray, np.ndarray]:
    """(inputs (k, T, C) float32, fault start (k,) [s], NaN for nominal) of ``(class, seed)``.

    ``full``: the monitor's 33 inputs (sensors, then valve features); else the 7 sensors.
    """
    from propanom_classify.monitor import run_inputs
    from propanom_sim.twin.sampling import sample_settings
    from propanom_sim.twin.simulate import simulate

    xs, starts = [], []
    for class_id, seed in items:
        trial = simulate(sample_settings(class_id=int(class_id), seed=int(seed)))
        x = run_inputs(trial)[1] if full else trial.sensors
        xs.append(np.asarray(x, dtype=np.float32))
        starts.append(float(trial.anomaly_start))
    return np.stack(xs), np.asarray(starts)


def simulate_set(
    name: str,
    items: list[tuple[int, int]],
    full: bool,
    data_dir: Path,
    workers: int,
    chunk: int = 8,
) -> tuple[np.ndarray, np.ndarray]:
    """Simulate one set (or reuse ``data_dir/NAME.npy`` written for the same plan)."""
    from tqdm import tqdm

    from propanom_sim.batch.parallel import TaskPool

    data_dir.mkdir(parents=True, exist_ok=True)
    x_path, meta_path = data_dir / f"{name}.npy", data_dir / f"{name}.json"
    meta = {"items": [list(map(int, it)) for it in items], "full": full}
    if meta_path.is_file() and x_path.is_file():
        old = json.loads(meta_path.read_text())
        if old.get("items") == meta["items"] and old.get("full") == full:
            return np.load(x_path, mmap_mode="r"), np.asarray(old["start_s"], dtype=np.float64)
    pieces = [items[i : i + chunk] for i in range(0, len(items), chunk)]
    tasks = [(f"{name}-{k}", (piece, full)) for k, piece in enumerate(pieces)]
    xs, starts = [], []
    with (
        tqdm(total=len(items), desc=f"simulate {name}", unit="run", file=sys.stderr) as bar,
        TaskPool(workers=workers) as pool,
    ):
        for _, (x, s) in pool.map_ordered(simulate_chunk, tasks):
            xs.append(x)
            starts.append(s)
            bar.update(len(s))
    x = np.concatenate(xs)
    start = np.concatenate(starts)
    np.save(x_path, x)
    meta["start_s"] = [None if np.isnan(v) else float(v) for v in start]
    meta_path.write_text(json.dumps(meta))
    return x, start


# ---------------------------------------------------------------------- scoring
def detection(
    first: np.ndarray, start_s: np.ndarray, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(detected, early, delay [s]) per run from first-alarm samples (-1 never, -2 n/a).

    Detected: the first alarm is at or after the fault's start; early: before it (a false
    alarm, not a detection); delay: alarm time minus start (NaN unless detected).
    """
    first = np.asarray(first)
    t = np.where(first >= 0, times[np.maximum(first, 0)], np.nan)
    with np.errstate(invalid="ignore"):
        detected = (first >= 0) & (t >= start_s - 1e-9)
        early = (first >= 0) & (t < start_s - 1e-9)
    delay = np.where(detected, t - start_s, np.nan)
    return detected, early, delay


def summarise(
    first: np.ndarray, start_s: np.ndarray, times: np.ndarray, rows: np.ndarray
) -> dict[str, Any]:
    """Figures of the runs ``rows``: share detected, early count, delay median and p90."""
    f, s = np.asarray(first)[rows], np.asarray(start_s)[rows]
    ok = f != UNAVAILABLE
    detected, early, delay = detection(f[ok], s[ok], times)
    n = int(ok.sum())
    d = delay[np.isfinite(delay)]
    return {
        "n": n,
        "n_unavailable": int((~ok).sum()),
        "alarmed": float(detected.mean()) if n else None,
        "n_alarmed": int(detected.sum()),
        "early": int(early.sum()),
        "delay_median_s": float(np.median(d)) if d.size else None,
        "delay_p90_s": float(np.percentile(d, 90)) if d.size else None,
    }


def false_alarm_rate(first: np.ndarray) -> float | None:
    """Share of (nominal) runs alarmed at any sample, of those assessed."""
    f = np.asarray(first)
    f = f[f != UNAVAILABLE]
    return float(np.mean(f >= 0)) if f.size else None


def parts_first_alarms(monitor, x: np.ndarray, chunk: int = 64) -> dict[str, np.ndarray]:
    """First alarm of the monitor's detector, valve limit checks, band check (its own band
    redline, at the margin its card calibrated) and sensor checks, alone.

    The detector's causal fraction over the alarm rule's threshold, the valve limit
    fractions and the band's fraction, each held for the rule's persistence, and the first
    sample failing the sensor checks (a part the monitor lacks: -1, never);
    ``x (M, T, len(ALL_INPUTS))``: the monitor's inputs. The detector and the band see what
    the monitor gives them: a dropped sensor's last good value.
    """
    from propanom_classify.monitor import ALL_INPUTS, NO_CHANNEL, hold_last_good

    level = AlarmRule(1.0, monitor.rule.persistence)
    det_cols = np.array([ALL_INPUTS.index(c) for c in monitor.detector.channels])
    keys = ("detector", "valve checks", "band check", "sensor checks")
    out = {k: np.full(len(x), -1, dtype=np.int64) for k in keys}
    for lo in range(0, len(x), chunk):
        raw = np.asarray(x[lo : lo + chunk], dtype=np.float64)
        if getattr(monitor, "sensor_checks", None) is not None:
            out["sensor checks"][lo : lo + chunk] = first_true(
                monitor.sensor_faults(raw) != NO_CHANNEL
            )
        xc = hold_last_good(raw)
        f = monitor.detector.causal_fractions(xc[..., det_cols], allow_nan=True)
        out["detector"][lo : lo + chunk] = level.first_alarm(f / monitor.rule.threshold)
        if monitor.shift_bounds is not None:
            v = monitor.limit_fractions(xc).max(-1)
            out["valve checks"][lo : lo + chunk] = level.first_alarm(v)
        if getattr(monitor, "band", None) is not None:
            out["band check"][lo : lo + chunk] = level.first_alarm(monitor.band_fraction(xc))
    return out


def monitor_first_alarms(
    monitor, x: np.ndarray, ids: Sequence[str], chunk: int = 32, progress=None
) -> tuple[dict[str, np.ndarray], list[str]]:
    """First alarm of the monitor's operator state (state != 0) and of its parts, per run.

    Parts: :func:`parts_first_alarms` and the classifier alarm rule alone. A run the
    monitor refuses (ValueError: e.g. non-finite inputs) gets :data:`UNAVAILABLE` for the
    monitor and the classifier alarm; the second return value says why, one line per run.
    """
    from propanom_classify.monitor import classifier_score

    m = len(ids)
    out = {k: np.full(m, UNAVAILABLE, dtype=np.int64) for k in (MONITOR, "classifier alarm")}
    out |= parts_first_alarms(monitor, x)
    errors: list[str] = []

    def one(lo: int, hi: int) -> None:
        xc = np.asarray(x[lo:hi], dtype=np.float64)
        runs = monitor.assess_inputs(list(ids[lo:hi]), xc)
        out[MONITOR][lo:hi] = first_true(np.stack([r.state != catalog.NOMINAL for r in runs]))
        if monitor.classifier_rule is not None:
            score = classifier_score(np.stack([r.proba for r in runs]))
            out["classifier alarm"][lo:hi] = monitor.classifier_rule.first_alarm(score)
        else:
            out["classifier alarm"][lo:hi] = -1

    for lo in range(0, m, chunk):
        hi = min(lo + chunk, m)
        try:
            one(lo, hi)
        except ValueError:
            for i in range(lo, hi):
                try:
                    one(i, i + 1)
                except ValueError as exc:
                    errors.append(f"{ids[i]}: {exc}")
        if progress is not None:
            progress(hi - lo)
    return out, errors


def overlap(a: np.ndarray, b: np.ndarray, start_s: np.ndarray, times: np.ndarray) -> dict:
    """Trials detected by both, by ``a`` only, by ``b`` only, by neither (assessed by both)."""
    ok = (a != UNAVAILABLE) & (b != UNAVAILABLE)
    da = detection(a[ok], start_s[ok], times)[0]
    db = detection(b[ok], start_s[ok], times)[0]
    return {
        "both": int((da & db).sum()),
        "only_a": int((da & ~db).sum()),
        "only_b": int((~da & db).sum()),
        "neither": int((~da & ~db).sum()),
    }


def union_first(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """First alarm of the union of two latched alarms (-1 never; n/a if either is n/a)."""
    a, b = np.asarray(a), np.asarray(b)
    big = np.iinfo(np.int64).max
    u = np.minimum(np.where(a >= 0, a, big), np.where(b >= 0, b, big))
    u = np.where(u == big, -1, u)
    return np.where((a == UNAVAILABLE) | (b == UNAVAILABLE), UNAVAILABLE, u)


# ---------------------------------------------------------------------- rows
def table_rows(faults: Sequence[Fault], fault_ids: np.ndarray) -> list[dict[str, Any]]:
    """Rows: each trained class, each out-of-catalog fault, and, for out-of-catalog faults
    of one kind and mode on several channels, the aggregate over channels first."""
    rows: list[dict[str, Any]] = []
    for f in faults:
        if f.kind == "valve":
            rows.append({"label": f"{f.id} {f.name}", "ids": [f.id], "kind": f.kind, "fault": f})
    novel = [f for f in faults if f.kind != "valve"]
    groups: dict[tuple[str, str], list[Fault]] = {}
    for f in novel:
        groups.setdefault((f.kind, f.mode), []).append(f)
    for (kind, mode), fs in groups.items():
        if len(fs) > 1:
            rows.append(
                {
                    "label": f"{kind}: {mode} (all {len(fs)})",
                    "ids": [f.id for f in fs],
                    "kind": kind,
                    "aggregate": True,
                }
            )
        for f in fs:
            rows.append(
                {
                    "label": f"{f.id} {f.name}",
                    "ids": [f.id],
                    "kind": kind,
                    "fault": f,
                    "detail": len(fs) > 1,  # shown in the per-channel table
                }
            )
    for r in rows:
        r["rows"] = np.flatnonzero(np.isin(fault_ids, r["ids"]))
    return rows


def channel_right(
    channels_out: np.ndarray, detected: np.ndarray, channel: np.ndarray, rows: np.ndarray
) -> float | None:
    """Of the detected runs ``rows``, the share whose first alarm names the faulted channel.

    ``channels_out (M, P)`` at the first alarm, ``detected (M,)``, ``channel (M,)`` index of
    each run's faulted channel (-1: none; such runs are left out).
    """
    sel = rows[detected[rows] & (channel[rows] >= 0)]
    return float(channels_out[sel, channel[sel]].mean()) if sel.size else None


# ---------------------------------------------------------------------- output
def _pct(v: float | None, digits: int = 0) -> str:
    return "—" if v is None else f"{100 * v:.{digits}f} %"


def _cell(s: dict[str, Any]) -> str:
    if s["alarmed"] is None:
        return "n/a"
    d = s["delay_median_s"]
    cell = _pct(s["alarmed"]) + ("" if d is None else f" · {d:.1f} s")
    if s["early"]:
        cell += f" ({s['early']} early)"
    if s["n_unavailable"]:
        cell += f" ({s['n_unavailable']} n/a)"
    return cell


def markdown(
    report: dict[str, Any], columns: Sequence[str], detail: bool = False, footer: bool = True
) -> str:
    """A table: per row, each method's share alarmed · median delay, then nominal runs.

    ``detail``: the per-channel rows of faults shown aggregated (else every other row).
    """
    head = "| fault | trials | " + " | ".join(METHOD_LABELS.get(m, m) for m in columns) + " |"
    lines = [head, "|---|---|" + "---|" * len(columns)]
    for r in report["rows"]:
        if bool(r.get("detail")) != detail:
            continue
        label = f"**{r['label']}**" if r.get("aggregate") else r["label"]
        n = r["scores"][columns[0]]["n"] + r["scores"][columns[0]]["n_unavailable"]
        cells = " | ".join(_cell(r["scores"][m]) for m in columns)
        lines.append(f"| {label} | {n} | {cells} |")
    if not footer:
        return "\n".join(lines)
    for name in ("all trained classes", "all out-of-catalog faults"):
        tot = report["totals"].get(name)
        if tot:
            n = tot[columns[0]]["n"] + tot[columns[0]]["n_unavailable"]
            lines.append(f"| *{name}* | {n} | " + " | ".join(_cell(tot[m]) for m in columns) + " |")
    fa = report["false_alarms"]
    nn = report["sizes"]["nominal"]
    lines.append(
        f"| nominal runs alarmed (fresh) | {nn} | "
        + " | ".join(_pct(fa[m]["fresh"], 1) for m in columns)
        + " |"
    )
    lines.append(
        f"| nominal runs alarmed (calibration) | {report['sizes']['calib']} | "
        + " | ".join(_pct(fa[m].get("calibration"), 1) for m in columns)
        + " |"
    )
    return "\n".join(lines)


def overlap_table(report: dict[str, Any]) -> str:
    """Per method and fault set: trials only propanom detects, only the method, both."""
    sets = list(report["overlap_with_propanom"])
    head = "| method | " + " | ".join(
        f"{s}: propanom only | {s}: method only | {s}: both | {s}: neither" for s in sets
    )
    lines = [head + " |", "|---|" + "---|---|---|---|" * len(sets)]
    methods = list(report["overlap_with_propanom"][sets[0]])
    for m in methods:
        cells = []
        for s in sets:
            o = report["overlap_with_propanom"][s][m]
            cells.append(f"{o['only_a']} | {o['only_b']} | {o['both']} | {o['neither']}")
        lines.append(f"| {METHOD_LABELS.get(m, m)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def channel_table(report: dict[str, Any]) -> str:
    """Sensor faults: of the trials a redline detects, the share naming the faulted channel."""
    rows = [r for r in report["rows"] if "channel_right" in r and not r.get("detail")]
    methods = list(rl.METHODS)
    head = "| sensor fault | " + " | ".join(f"{m}: channel right" for m in methods) + " |"
    lines = [head, "|---|" + "---|" * len(methods)]
    for r in rows:
        lines.append(
            f"| {r['label']} | " + " | ".join(_pct(r["channel_right"][m]) for m in methods) + " |"
        )
    return "\n".join(lines)


def figure(report: dict[str, Any], columns: Sequence[str], path: Path) -> None:
    """Share alarmed and median delay per row, one colour per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in report["rows"] if not r.get("detail")]
    labels = [r["label"] for r in rows]
    y = np.arange(len(rows))
    h = 0.8 / len(columns)
    fig, (a1, a2) = plt.subplots(
        1, 2, figsize=(13, 0.32 * len(rows) + 2.0), sharey=True, constrained_layout=True
    )
    colours = plt.get_cmap("tab10")
    for k, m in enumerate(columns):
        share = [100 * (r["scores"][m]["alarmed"] or 0.0) for r in rows]
        delay = [r["scores"][m]["delay_median_s"] for r in rows]
        off = (k - (len(columns) - 1) / 2) * h
        a1.barh(y + off, share, h, label=METHOD_LABELS.get(m, m), color=colours(k))
        dy = [yy + off for yy, d in zip(y, delay, strict=True) if d is not None]
        dv = [max(d, 0.1) for d in delay if d is not None]
        a2.scatter(dv, dy, s=14, color=colours(k))
    a1.set_yticks(y, labels, fontsize=7)
    a1.invert_yaxis()
    a1.set_xlabel("trials alarmed at or after the fault's start [%]")
    a1.set_xlim(0, 100)
    fig.legend(
        *a1.get_legend_handles_labels(),
        loc="outside lower center",
        ncols=len(columns),
        fontsize=8,
    )
    a2.set_xscale("log")
    a2.set_xlabel("median detection delay [s] (alarmed trials)")
    for ax in (a1, a2):
        ax.grid(axis="x", alpha=0.3)
    fa = report["false_alarms"]
    fig.suptitle(
        f"Redlines vs propanom at a {100 * report['budget']:.0f} % per-run nominal budget; "
        "fresh nominal runs alarmed: "
        + ", ".join(f"{m} {_pct(fa[m]['fresh'], 1)}" for m in columns),
        fontsize=9,
    )
    fig.savefig(path, dpi=130)
    plt.close(fig)


# ---------------------------------------------------------------------- the tool
def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="propanom-redlines", description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, required=True, help="seed of the held-out sets")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--per-class", type=int, default=6, help="trials per fault (default 6)")
    p.add_argument("--nominal", type=int, default=200, help="fresh nominal runs (default 200)")
    p.add_argument("--calib", type=int, default=400, help="calibration nominal runs (400)")
    p.add_argument("--fit", type=int, default=480, help="nominal runs the redlines fit (480)")
    p.add_argument(
        "--budget",
        type=float,
        default=None,
        help=f"each redline's per-run nominal budget (default {BUDGET})",
    )
    p.add_argument(
        "--persistence", type=int, default=None, help="samples (default: the card's alarm rule)"
    )
    p.add_argument("--card", default=None, help="monitor card (default: the shipped one)")
    p.add_argument(
        "--classes", default=None, help="comma-separated fault ids (default: all, novel too)"
    )
    p.add_argument("--no-novel", action="store_true", help="leave out catalog.NOVEL")
    p.add_argument("--workers", type=int, default=2, help="local processes (default 2)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_main("propanom-redlines", lambda: _main(args))


def _check_args(args: argparse.Namespace) -> None:
    for name, lo in (("per_class", 1), ("nominal", 1), ("calib", 1), ("fit", 2), ("workers", 1)):
        v = getattr(args, name)
        if v < lo:
            raise UsageError(f"--{name.replace('_', '-')} must be >= {lo}, got {v}")
    if args.budget is not None and not 0.0 <= args.budget < 1.0:
        raise UsageError(f"--budget must be in [0, 1), got {args.budget}")
    if args.persistence is not None and args.persistence < 1:
        raise UsageError(f"--persistence must be >= 1, got {args.persistence}")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")


def select_faults(spec: str | None, novel: bool) -> list[Fault]:
    """The faults ``--classes`` names (all by default)."""
    every = fault_list(novel=True)
    if spec is None:
        return [f for f in every if novel or f.kind == "valve"]
    by_id = {f.id: f for f in every}
    try:
        ids = [int(s) for s in spec.split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"classes must be comma-separated integers, got {spec!r}") from None
    bad = [i for i in ids if i not in by_id]
    if bad or not ids:
        known = f"1..{catalog.N_CLASSES - 1}"
        if len(every) > catalog.N_CLASSES - 1:
            known += f" and the out-of-catalog ids {every[catalog.N_CLASSES - 1].id}.."
            known += str(every[-1].id)
        raise ValueError(f"unknown fault id(s) {bad or spec!r}; known: {known}")
    return [by_id[i] for i in dict.fromkeys(ids)]


def _main(args: argparse.Namespace) -> int:
    _check_args(args)
    from tqdm import tqdm

    from propanom_classify.monitor import DEFAULT_CARD, load_monitor

    card_path = Path(args.card) if args.card else DEFAULT_CARD
    if not card_path.is_file():
        raise MonitorCardError(f"{card_path}: no monitor card")
    try:
        card = json.loads(card_path.read_text())
        rule = AlarmRule.from_dict(card["alarm"])
    except (json.JSONDecodeError, KeyError, TypeError, UnicodeDecodeError) as exc:
        raise MonitorCardError(f"{card_path}: not a monitor card ({exc})") from None
    budget = args.budget if args.budget is not None else BUDGET
    persistence = args.persistence if args.persistence is not None else rule.persistence
    faults = select_faults(args.classes, not args.no_novel)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{out}: cannot create it ({exc.strerror})") from None
    t0 = time.time()
    sets = plan_sets(args.seed, faults, args.per_class, args.nominal, args.calib, args.fit)
    detector_seeds = {int(s) for s in card.get("detector", {}).get("nominal_seeds", [])}
    shared = sorted(s for items in sets.values() for _, s in items if s in detector_seeds)
    if shared:
        raise UsageError(f"--seed {args.seed}: {len(shared)} trial seeds are the detector's")

    data = out / "data"
    x_fit, _ = simulate_set("fit", sets["fit"], False, data, args.workers)
    x_cal, _ = simulate_set("calib", sets["calib"], True, data, args.workers)
    x_nom, _ = simulate_set("nominal", sets["nominal"], True, data, args.workers)
    x_flt, start_flt = simulate_set("faults", sets["faults"], True, data, args.workers)
    times = catalog.sample_times()
    if x_flt.shape[1] != times.size:
        raise ValueError(f"runs have {x_flt.shape[1]} samples, expected {times.size}")
    n_ch = len(catalog.CHANNELS)

    # Redlines: fit, calibrate, score the fresh nominal and the fault runs.
    first: dict[str, np.ndarray] = {}
    first_cal: dict[str, np.ndarray] = {}
    chans: dict[str, np.ndarray] = {}
    fa: dict[str, dict[str, float | None]] = {}
    fitted: dict[str, Any] = {}
    for method in rl.METHODS:
        red = rl.make(method, persistence=persistence)
        red.fit(np.asarray(x_fit, dtype=np.float64)).calibrate(x_cal[..., :n_ch], budget)
        first_cal[method] = red.first_alarms(x_cal[..., :n_ch]).first_alarm
        nom = red.first_alarms(x_nom[..., :n_ch])
        flt = red.first_alarms(x_flt[..., :n_ch])
        first[method] = np.concatenate([flt.first_alarm, nom.first_alarm])
        chans[method] = flt.channels_out
        fa[method] = {
            "calibration": red.calibration_.calibration_run_rate,
            "fresh": false_alarm_rate(nom.first_alarm),
        }
        fitted[method] = red.to_dict()
        print(
            f"propanom-redlines: {method}: margin {red.margin:.4g}, nominal runs alarmed "
            f"{_pct(fa[method]['calibration'], 1)} (calibration), "
            f"{_pct(fa[method]['fresh'], 1)} (fresh)",
            file=sys.stderr,
        )

    # The monitor: the operator alarm on the same runs.
    monitor = load_monitor(
        card_path, say=lambda s: print(f"propanom-redlines: {s}", file=sys.stderr)
    )
    ids = [f"class{c}-seed{s}" for c, s in sets["faults"] + sets["nominal"]]
    n_flt = len(sets["faults"])
    with tqdm(total=len(ids), desc="monitor", unit="run", file=sys.stderr) as bar:
        mon_f, err_f = monitor_first_alarms(monitor, x_flt, ids[:n_flt], progress=bar.update)
        mon_n, err_n = monitor_first_alarms(monitor, x_nom, ids[n_flt:], progress=bar.update)
    for k in mon_f:
        first[k] = np.concatenate([mon_f[k], mon_n[k]])
    first_cal |= parts_first_alarms(monitor, x_cal)
    for method in rl.METHODS:
        union = f"{method} + valve checks"
        first[union] = union_first(first[method], first["valve checks"])
        first_cal[union] = union_first(first_cal[method], first_cal["valve checks"])
    # Every rule-based check together: the band, the valve limit and the sensor checks.
    for f in (first, first_cal):
        f[ALL_CHECKS] = union_first(f["band + valve checks"], f["sensor checks"])
    for k in first:
        if k not in fa:
            fa[k] = {"fresh": false_alarm_rate(first[k][n_flt:])}
        fa[k]["calibration"] = false_alarm_rate(first_cal[k]) if k in first_cal else None

    fault_ids = np.array([c for c, _ in sets["faults"]])
    start = np.concatenate([start_flt, np.full(len(sets["nominal"]), np.nan)])
    methods = list(first)
    rows = table_rows(faults, fault_ids)
    by_id = {f.id: f for f in faults}
    index = [by_id[c].channel_index for c in fault_ids]
    channel = np.array([-1 if i is None else i for i in index], dtype=np.int64)
    detected = {m: detection(first[m][:n_flt], start_flt, times)[0] for m in rl.METHODS}
    for r in rows:
        r["scores"] = {m: summarise(first[m], start, times, r["rows"]) for m in methods}
        if (channel[r["rows"]] >= 0).any():
            r["channel_right"] = {
                m: channel_right(chans[m], detected[m], channel, r["rows"]) for m in rl.METHODS
            }
    totals, overlaps = {}, {}
    trained = np.flatnonzero(fault_ids < catalog.N_CLASSES)
    novel = np.flatnonzero(fault_ids >= catalog.N_CLASSES)
    for name, sel in (("all trained classes", trained), ("all out-of-catalog faults", novel)):
        if sel.size:
            totals[name] = {m: summarise(first[m], start, times, sel) for m in methods}
            overlaps[name] = {
                m: overlap(first[MONITOR][sel], first[m][sel], start_flt[sel], times)
                for m in methods
                if m != MONITOR
            }

    report: dict[str, Any] = {
        "tool": "propanom-redlines",
        "argv": sys.argv[1:],
        "seed": args.seed,
        "budget": budget,
        "persistence": persistence,
        "card": str(card_path),
        "sizes": {k: len(v) for k, v in sets.items()} | {"per_class": args.per_class},
        "redlines": fitted,
        "false_alarms": fa,
        "rows": [
            {k: v for k, v in r.items() if k not in ("rows", "fault")}
            | ({"fault": vars(r["fault"])} if "fault" in r else {})
            for r in rows
        ],
        "totals": totals,
        "overlap_with_propanom": overlaps,
        "monitor_unavailable": err_f + err_n,
        "trials": [
            {"class_id": int(c), "seed": int(s), "start_s": None if np.isnan(t) else float(t)}
            | {m: int(first[m][i]) for m in methods}
            for i, ((c, s), t) in enumerate(
                zip(sets["faults"] + sets["nominal"], start, strict=True)
            )
        ],
        "wall_s": time.time() - t0,
    }
    main_cols = [*rl.METHODS, MONITOR]
    part_cols = [*PARTS, "phase + valve checks", "band + valve checks", ALL_CHECKS, MONITOR]
    figure_cols = ["static", "phase", "band", "band + valve checks", MONITOR]
    text = (
        f"# Redlines vs propanom (seed {args.seed})\n\n"
        f"Budget {100 * budget:.0f} % of nominal runs per method, persistence {persistence} "
        f"samples; {args.per_class} trials per fault, {len(sets['nominal'])} fresh nominal "
        f"runs; redlines fitted on {len(sets['fit'])} and calibrated on "
        f"{len(sets['calib'])} nominal runs. Cell: share of trials alarmed at or after the "
        "fault's start · median delay.\n\n"
        + markdown(report, main_cols)
        + "\n\n## The monitor's parts, and redlines with the valve limit checks\n\n"
        + markdown(report, part_cols)
        + "\n"
    )
    if any(r.get("detail") for r in rows):
        text += "\n## Out-of-catalog faults per channel\n\n" + markdown(
            report, main_cols, detail=True, footer=False
        )
        text += "\n\n" + channel_table(report) + "\n"
    text += "\n## Trials detected by propanom and not by the redlines, and the reverse\n\n"
    text += overlap_table(report) + "\n"
    (out / "redlines.md").write_text(text)
    (out / "redlines.json").write_text(json.dumps(report, indent=1, default=json_default))
    figure(report, figure_cols, out / "redlines.png")
    print(text)
    if err_f or err_n:
        print(
            f"propanom-redlines: the monitor could not assess {len(err_f + err_n)} run(s), "
            f"first: {(err_f + err_n)[0]}",
            file=sys.stderr,
        )
    print(
        f"propanom-redlines: wrote {out / 'redlines.md'}, .json, .png ({time.time() - t0:.0f} s)",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
