"""Faults outside the catalog: does the operator state say "unknown" or "sensor fault"?

``propanom-novel-eval --out DIR --seed S`` simulates fresh runs of every out-of-catalog fault
(``catalog.NOVEL``: sensor faults on each channel, plant faults outside the valve catalog;
never seen by training, calibration or model selection) and of every trained class, and
scores the monitor's operator state (``Monitor.assess``) on them:

- out-of-catalog faults, per fault: share alarmed; among the alarmed, the share whose first
  report is a trained class (wrong by construction), the share called a sensor fault and,
  for sensor faults, the share naming the right channel; target >= 80 % of alarmed ones not
  reported as a trained class, and the right channel >= 80 %;
- instrument faults (a limit switch broken, stuck made or chattering on a healthy valve;
  the valve telemetry lost): among the alarmed, the share not named a valve failure and
  the share naming the right valve's instrument (valve and switch); targets >= 80 % each,
  with >= 80 % alarmed (issue 22);
- trained classes: among the alarmed, the share never reported as a class (left "unknown")
  and the share called a sensor fault; target <= 5 % unknown.

``--kinds instrument`` runs one kind of out-of-catalog fault only; ``--no-switch-checks``
scores the monitor as it was before its switch checks (their columns read 0), for the
figure beside.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from propanom_classify._cli import Parser, run_main
from propanom_classify.instrument_faults import instrument_names
from propanom_classify.monitor import (
    INSTRUMENT_FAULT,
    SENSOR_FAULT,
    SWITCH_CHECK_COLUMNS,
    UNKNOWN,
    Assessment,
    load_monitor,
    run_inputs,
)
from propanom_sim import catalog


def plan(
    seed: int, per_fault: int, per_class: int, kinds: Sequence[str] | None = None
) -> list[tuple[int, int]]:
    """(class id, seed) of every run: ``per_fault`` of each out-of-catalog fault, then
    ``per_class`` of each trained class, each run with a seed of its own
    (``generate.trial_seed(seed, i)``). A seed fixes a run's nominal dispersion, so runs
    sharing seeds would share it too, and one nominal run that alarms would make every fault
    with its seed "early" (it did: 44 of 236 runs with seeds ``seed + k``)."""
    from propanom_sim.batch.generate import trial_seed

    ids = [f.id for f in catalog.NOVEL if not kinds or f.kind in kinds for _ in range(per_fault)]
    ids += [c for c in range(1, catalog.N_CLASSES) for _ in range(per_class)]
    return [(c, trial_seed(seed, i)) for i, c in enumerate(ids)]


def _simulate(job: tuple[int, int]) -> tuple[int, int, np.ndarray, float]:
    """(class id, seed, (T, inputs) monitor inputs, fault start s) of one fresh run."""
    from propanom_sim import sample_settings, simulate

    class_id, seed = job
    trial = simulate(sample_settings(class_id=class_id, seed=seed))
    return class_id, seed, run_inputs(trial)[1], float(trial.settings.anomaly_start_s)


def outcome(a: Assessment, start_s: float) -> dict:
    """What the operator was told on one run: alarmed (first alarm at or after the fault's
    start; an earlier one is a false alarm, "early"), the first report (a class, "sensor
    fault" or "unknown") and the channel named."""
    times = catalog.sample_times()
    raised = np.flatnonzero(a.alarm)
    early = bool(raised.size) and bool(times[raised[0]] < (start_s if np.isfinite(start_s) else 0))
    alarmed = bool(raised.size) and not early
    shown = a.state[a.alarm]
    classes = shown[shown > 0]
    # The sensor-fault state is latched and the reported class stays: what the operator was
    # told first is the first alarmed state that is not "unknown".
    told = shown[shown != UNKNOWN]
    if not alarmed:
        first = "early" if early else "none"
    elif not told.size:
        first = "unknown"
    else:
        first = {SENSOR_FAULT: "sensor fault", INSTRUMENT_FAULT: "instrument fault"}.get(
            int(told[0]), "class"
        )
    channel = int(a.sensor_channel[-1]) if a.sensor_channel is not None else -1
    lying = instrument_names(int(a.instrument[-1])) if a.instrument is not None else ("", "")
    return {
        "alarmed": alarmed,
        "early": early,
        "first": first,
        "class": int(classes[0]) if classes.size else 0,
        "channel": catalog.CHANNELS[channel] if channel >= 0 else None,
        "instrument": " ".join(n for n in lying if n) or None,
        "ends_unknown": bool(alarmed and int(a.state[-1]) == UNKNOWN),
    }


def summarize(rows: list[dict]) -> dict:
    """Per fault id and per group: counts and shares (of the alarmed runs)."""

    def stats(rs: list[dict]) -> dict:
        alarmed = [r for r in rs if r["alarmed"]]
        n = len(alarmed)
        out = {"runs": len(rs), "alarmed": n, "alarmed_share": n / len(rs) if rs else None}
        for key in ("class", "sensor fault", "instrument fault", "unknown"):
            k = sum(r["first"] == key for r in alarmed)
            out[f"{key.replace(' ', '_')}_share"] = k / n if n else None
        out["not_a_trained_class_share"] = (
            sum(r["first"] != "class" for r in alarmed) / n if n else None
        )
        for what in ("channel", "instrument"):  # the sensor, or the valve switch, named right
            if any(r.get(f"true_{what}") for r in rs):
                named = [r for r in alarmed if r.get(f"true_{what}")]
                right = sum(r[what] == r[f"true_{what}"] for r in named)
                out[f"right_{what}_share"] = right / len(named) if named else None
        return out

    by_id: dict[str, dict] = {}
    for cid in sorted({r["class_id"] for r in rows}):
        by_id[str(cid)] = {
            "name": catalog.class_name(cid),
            **stats([r for r in rows if r["class_id"] == cid]),
        }
    novel = [r for r in rows if catalog.is_novel(r["class_id"])]
    trained = [r for r in rows if not catalog.is_novel(r["class_id"])]
    groups = {
        "all out-of-catalog": stats(novel),
        "sensor faults": stats([r for r in novel if r["kind"] == "sensor"]),
        "plant faults": stats([r for r in novel if r["kind"] == "plant"]),
        "instrument faults": stats([r for r in novel if r["kind"] == "instrument"]),
        "trained classes": stats(trained),
    }
    for mode in sorted({r["mode"] for r in novel}):
        groups[f"mode: {mode}"] = stats([r for r in novel if r["mode"] == mode])
    for switch in catalog.SWITCHES:
        for mode in catalog.SWITCH_FAULT_MODES:
            rs = [r for r in novel if r.get("switch") == switch and r["mode"] == mode]
            if rs:
                groups[f"{switch.value} switch {mode.value}"] = stats(rs)
    groups = {k: v for k, v in groups.items() if v["runs"]}
    return {"per_fault": by_id, "groups": groups}


def table(summary: dict) -> str:
    """Markdown: per group and per fault, alarmed and what the alarmed runs were called."""

    def pct(x) -> str:
        return "—" if x is None else f"{100 * x:.0f} %"

    head = (
        "| faults | runs | alarmed | not a trained class | sensor fault | instrument fault "
        "| unknown | trained class | right channel | right instrument |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )

    def line(name: str, s: dict) -> str:
        return (
            f"| {name} | {s['runs']} | {pct(s['alarmed_share'])} | "
            f"{pct(s['not_a_trained_class_share'])} | {pct(s['sensor_fault_share'])} | "
            f"{pct(s['instrument_fault_share'])} | "
            f"{pct(s['unknown_share'])} | {pct(s['class_share'])} | "
            f"{pct(s.get('right_channel_share'))} | {pct(s.get('right_instrument_share'))} |\n"
        )

    out = head + "".join(line(k, v) for k, v in summary["groups"].items())
    out += (
        "\n" + head + "".join(line(f"{k} {v['name']}", v) for k, v in summary["per_fault"].items())
    )
    return out


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="propanom-novel-eval", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="folder for novel-eval.json and novel-eval.md")
    p.add_argument(
        "--seed", type=int, required=True, help="seed of the run seeds (fresh: never tuned on)"
    )
    p.add_argument("--per-fault", type=int, default=3, help="runs per out-of-catalog fault")
    p.add_argument("--per-class", type=int, default=3, help="runs per trained anomaly class")
    p.add_argument("--monitor", default=None, help="monitor card (default: the shipped one)")
    p.add_argument(
        "--kinds",
        default="",
        help="out-of-catalog kinds to run, comma-separated (sensor, plant, instrument; "
        "default all)",
    )
    p.add_argument(
        "--no-switch-checks",
        action="store_true",
        help="score the monitor without its switch checks (as before issue 22)",
    )
    p.add_argument("--workers", type=int, default=2)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_main("propanom-novel-eval", lambda: _main(args))


def _main(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    monitor = load_monitor(args.monitor)
    kinds = [k for k in args.kinds.split(",") if k]
    unknown = sorted(set(kinds) - {k.value for k in catalog.NovelKind})
    if unknown:
        raise ValueError(f"--kinds {unknown}: the kinds are {[k.value for k in catalog.NovelKind]}")
    jobs = plan(args.seed, args.per_fault, args.per_class, kinds)
    rows = []
    with ProcessPoolExecutor(args.workers) as pool:
        for class_id, seed, x, start in tqdm(
            pool.map(_simulate, jobs), total=len(jobs), desc="runs", unit="run"
        ):
            if args.no_switch_checks:
                x[:, SWITCH_CHECK_COLUMNS] = 0.0
            (a,) = monitor.assess([(f"{class_id}-{seed}", x)])
            row = {"class_id": class_id, "seed": seed, **outcome(a, start)}
            if catalog.is_novel(class_id):
                f = catalog.novel_by_id(class_id)
                row.update(kind=f.kind, mode=f.mode, true_channel=f.channel, switch=f.switch)
                if f.kind == catalog.NovelKind.INSTRUMENT:
                    row["true_instrument"] = (
                        f"{f.valve} {f.switch}" if f.valve else "valve telemetry"
                    )
            rows.append(row)
    summary = summarize(rows)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "novel-eval.md").write_text(table(summary))
    (out / "novel-eval.json").write_text(json.dumps({"rows": rows, **summary}, indent=1))
    print(table(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
