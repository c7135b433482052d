"""The monitor on vehicles that are not the twin: twin-only beside commissioned.

``propanom-vehicle-eval --out DIR --seed S --vehicle K`` draws vehicle K of seed S, a second
build of the twin's hardware (:meth:`PlantDesign.perturbed`: strokes +-15 %, flow areas
+-8 %, heat transfer +-20 %, transducer gain 0.1 % and offset 1 noise sigma), commissions the
shipped monitor on ``--commission-runs`` of its nominal runs, and scores both monitors on
``--per-class`` trials of each class and ``--nominal`` nominal runs of it, fresh seeds
(none used for the commissioning). ``--vehicle twin`` scores the shipped monitor on the twin
itself on the same seeds. ``--report`` pools the vehicles' files in DIR into one table.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from propanom_classify._cli import Parser, json_default, run_main
from propanom_classify.metrics import operator_scores
from propanom_classify.monitor import Monitor, load_monitor
from propanom_sim import catalog, sample_settings, simulate
from propanom_sim.twin.design import DEFAULT_DESIGN, PlantDesign


def vehicle_design(seed: int, vehicle: str) -> PlantDesign:
    """The design of vehicle ``vehicle`` ("twin", or an integer) of ``seed``."""
    if vehicle == "twin":
        return DEFAULT_DESIGN
    return DEFAULT_DESIGN.perturbed(int(seed) * 1000 + int(vehicle))


def _seeds(seed: int, vehicle: str, n: int, stream: int) -> list[int]:
    tag = 0 if vehicle == "twin" else int(vehicle) + 1
    ss = np.random.SeedSequence([int(seed), 20, stream, tag if stream == 0 else 0])
    return [int(x >> 1) for x in ss.generate_state(n, np.uint64)]


def score_runs(monitor: Monitor, trials: list) -> dict:
    """The operator's numbers of ``monitor`` on simulated ``trials``."""
    runs = monitor.assess(trials)
    states = np.stack([a.state for a in runs])
    class_ids = np.array([t.class_id for t in trials])
    start = np.array([t.anomaly_start for t in trials])
    return operator_scores(states, class_ids, start, trials[0].time).to_dict()


def evaluate(args: argparse.Namespace) -> dict:
    design = vehicle_design(args.seed, args.vehicle)
    # The test runs share seeds across vehicles (stream 1): the twin's runs are the same
    # draws on the twin's build. Commissioning runs are the vehicle's own (stream 0).
    n_faults = args.per_class * (catalog.N_CLASSES - 1)
    test_seeds = _seeds(args.seed, args.vehicle, n_faults + args.nominal, 1)
    plan = [c for c in range(1, catalog.N_CLASSES) for _ in range(args.per_class)]
    plan += [0] * args.nominal
    trials = [
        simulate(sample_settings(c, s, design=design))
        for c, s in zip(plan, test_seeds, strict=True)
    ]
    shipped = load_monitor(args.card)
    out: dict = {"vehicle": args.vehicle, "seed": args.seed, "design": design.to_dict()}
    out["twin_only"] = score_runs(shipped, trials)
    if args.vehicle != "twin" and not args.twin_only:
        import time

        from propanom_classify.commissioning import commission

        cseeds = _seeds(args.seed, args.vehicle, args.commission_runs, 0)
        nominal = [simulate(sample_settings(0, s, design=design)) for s in cseeds]
        t = time.time()
        commissioned = commission(nominal, shipped)
        out["commission_s"] = time.time() - t
        out["identified"] = commissioned.design.to_dict()
        out["twin_fit"] = commissioned.card["commissioning"]["twin_fit"]
        out["commissioned"] = score_runs(commissioned, trials)
    return out


def summary(results: list[dict]) -> str:
    """A table of the four numbers per vehicle and pooled."""

    def row(name: str, s: dict) -> str:
        o, n = s["overall"], s["nominal"]
        median = o["delay_s"].get("median")
        delay = f"{median:.1f} s" if median is not None and np.isfinite(median) else "—"
        return (
            f"| {name} | {100 * o['alarmed']:.1f} % | {100 * o['first_class_confusable']:.1f} % "
            f"| {delay} | {100 * n['false_alarm_rate']:.1f} % "
            f"({n['n_alarmed']}/{n['n_trials']}) |"
        )

    lines = [
        "| vehicle, monitor | faults alarmed | first class right (confusable) | median delay "
        "| nominal alarmed |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        for mode in ("twin_only", "commissioned"):
            if mode in r:
                lines.append(row(f"{r['vehicle']}, {mode.replace('_', '-')}", r[mode]))
    vehicles = [r for r in results if r["vehicle"] != "twin"]
    if len(vehicles) > 1:
        for mode in ("twin_only", "commissioned"):
            if all(mode in r for r in vehicles):
                pool = _pool(vehicles, mode)
                lines.append(row(f"pooled ({len(vehicles)} vehicles), {mode}", pool))
    return "\n".join(lines)


def _pool(results: list[dict], mode: str) -> dict:
    """The overall and nominal figures of ``mode`` over several vehicles' trials (the faults
    come first in each vehicle's per-trial lists, then the nominal runs)."""
    alarmed, right, delays, nominal = [], [], [], []
    for r in results:
        s = r[mode]
        n = s["overall"]["n_trials"]
        t = s["per_trial"]
        alarmed += t["alarmed"][:n]
        right += t["right_confusable"][:n]
        delays += [d for d in t["delay_s"][:n] if d is not None]
        nominal += t["alarmed"][n:]
    return {
        "overall": {
            "alarmed": float(np.mean(alarmed)),
            "first_class_confusable": float(np.mean(right)),
            "delay_s": {"median": float(np.median(delays)) if delays else float("nan")},
        },
        "nominal": {
            "false_alarm_rate": float(np.mean(nominal)),
            "n_alarmed": int(np.sum(nominal)),
            "n_trials": len(nominal),
        },
    }


def pooled(results: list[dict], mode: str) -> dict:
    """Per class (1..24), over the vehicles: trials, alarmed and first class right
    (confusable set), and the nominal runs alarmed."""
    per = {}
    nominal = [0, 0]
    for r in results:
        if mode not in r:
            continue
        for c in r[mode]["per_class"]:
            if not c["n_trials"]:
                continue
            p = per.setdefault(c["class_id"], {"name": c["name"], "n": 0, "alarmed": 0, "right": 0})
            p["n"] += c["n_trials"]
            p["alarmed"] += c["n_alarmed"]
            p["right"] += round(c["first_class_confusable"] * c["n_trials"])
        nominal[0] += r[mode]["nominal"]["n_alarmed"]
        nominal[1] += r[mode]["nominal"]["n_trials"]
    return {"per_class": per, "nominal_alarmed": nominal}


def per_class_table(results: list[dict]) -> str:
    """Per class, pooled over the vehicles: the twin-only and the commissioned monitor."""
    vehicles = [r for r in results if r["vehicle"] != "twin"]
    twin = [r for r in results if r["vehicle"] == "twin"]
    modes = [("twin, shipped", pooled(twin, "twin_only"))] if twin else []
    modes += [
        ("vehicles, twin-only", pooled(vehicles, "twin_only")),
        ("vehicles, commissioned", pooled(vehicles, "commissioned")),
    ]
    head = "| class | " + " | ".join(f"{m} (alarmed / right)" for m, _ in modes) + " |"
    lines = [head, "|---|" + "---|" * len(modes)]
    ids = sorted(modes[-1][1]["per_class"]) or sorted(modes[0][1]["per_class"])
    for k in ids:
        cells = []
        for _, m in modes:
            p = m["per_class"].get(k)
            cells.append(f"{p['alarmed']}/{p['n']} / {p['right']}/{p['n']}" if p else "—")
        name = next(m["per_class"][k]["name"] for _, m in modes if k in m["per_class"])
        lines.append(f"| {k} {name} | " + " | ".join(cells) + " |")
    cells = [f"{m['nominal_alarmed'][0]}/{m['nominal_alarmed'][1]}" for _, m in modes]
    lines.append("| nominal runs alarmed | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="propanom-vehicle-eval", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--vehicle", default="0", help="an integer, or 'twin'")
    p.add_argument("--per-class", type=int, default=8)
    p.add_argument("--nominal", type=int, default=300)
    p.add_argument("--commission-runs", type=int, default=20)
    p.add_argument("--card", default=None, help="the monitor card (default: the shipped one)")
    p.add_argument(
        "--twin-only", action="store_true", help="score the card as it is, no commissioning"
    )
    p.add_argument("--report", action="store_true", help="pool the vehicle files in --out")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_main("propanom-vehicle-eval", lambda: _main(args))


def _main(args: argparse.Namespace) -> int:
    args.out.mkdir(parents=True, exist_ok=True)
    if args.report:
        files = sorted(args.out.glob("vehicle-*.json"))
        results = [json.loads(f.read_text()) for f in files]
        print(summary(results))
        print()
        print(per_class_table(results))
        return 0
    result = evaluate(args)
    path = args.out / f"vehicle-{args.vehicle}.json"
    path.write_text(json.dumps(result, indent=1, default=json_default))
    print(summary([result]))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
