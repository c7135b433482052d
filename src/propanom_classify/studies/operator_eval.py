"""The operator's four numbers on fresh twin runs, product mode and paper mode side by side.

``propanom-operator-eval --out DIR --seed S`` simulates a fresh held-out
set (every class ``--per-class`` times, ``--nominal`` nominal runs, seeds drawn from ``S``,
which no training, calibration or model selection used), with counterfactuals, and scores:

- the operator state of each monitor (``Monitor.assess_inputs``): share of faults alarmed,
  first reported class right (exact and within the confusable set), detection delay, share of
  nominal runs alarmed; per class (``metrics.operator_scores``);
- per-timestep macro P/R/F1 over all 25 classes of the model's most likely class against the
  injected labels, the paired labels and the paired labels with the post-failure correction.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from propanom_classify._cli import Parser, json_default, run_main
from propanom_classify.metrics import correct_post_failure, operator_scores, timestep_scores
from propanom_classify.monitor import Monitor, load_monitor
from propanom_classify.studies import study_data
from propanom_classify.studies.study import paired_labels
from propanom_sim import catalog
from propanom_sim.data.dataset import Dataset


def score(monitor: Monitor, ds: Dataset, labels_paired: np.ndarray) -> dict:
    """Operator scores and per-timestep scores of ``monitor`` on dataset ``ds``."""
    x = np.asarray(ds.inputs("sensors+valves")[:], dtype=np.float64)
    runs = monitor.assess_inputs([t["trial_id"] for t in ds.trials], x)
    states = np.stack([a.state for a in runs])
    start, end = ds.anomaly_window()
    ops = operator_scores(states, ds.class_ids, start, ds.times)
    pred = np.stack([a.proba.argmax(-1) for a in runs])
    truth = np.asarray(ds.labels_truth)
    corrected = correct_post_failure(labels_paired, pred, ds.class_ids, end, ds.times)
    return {
        "operator": ops,
        "timestep": {
            "truth": timestep_scores(truth.ravel(), pred.ravel()),
            "paired": timestep_scores(labels_paired.ravel(), pred.ravel()),
            "paired_corrected": timestep_scores(labels_paired.ravel(), corrected.ravel()),
        },
        "states": states,
    }


def side_by_side(modes: dict[str, object]) -> str:
    """Markdown: per class, each mode's alarmed share and first class right (confusable)."""

    def pct(x) -> str:
        return "—" if x is None else f"{100 * x:.0f} %"

    names = list(modes)
    head = "| class | " + " | ".join(
        f"{n}: alarmed | {n}: first class right | {n}: delay median [s]" for n in names
    )
    lines = [head + " |", "|---|" + "---|---|---|" * len(names)]
    rows = {n: modes[n].per_class for n in names}
    for i, r in enumerate(rows[names[0]]):
        cells = []
        for n in names:
            q = rows[n][i]
            d = q["delay_s"]["median"]
            cells.append(
                f"{pct(q['alarmed'])} | {pct(q['first_class_confusable'])} | "
                f"{'—' if d is None else f'{d:.1f}'}"
            )
        lines.append(f"| {r['class_id']} {r['name']} | " + " | ".join(cells) + " |")
    cells = []
    for n in names:
        o = modes[n].overall
        d = o["delay_s"]["median"]
        cells.append(
            f"{pct(o['alarmed'])} | {pct(o['first_class_confusable'])} | "
            f"{'—' if d is None else f'{d:.1f}'}"
        )
    lines.append("| all anomalies | " + " | ".join(cells) + " |")
    nominal = " | ".join(f"{pct(modes[n].nominal['false_alarm_rate'])} | | " for n in names)
    lines.append(f"| nominal runs alarmed | {nominal} |")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="propanom-operator-eval", description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, required=True, help="seed of the fresh set")
    p.add_argument("--per-class", type=int, default=8)
    p.add_argument("--nominal", type=int, default=300)
    p.add_argument("--card", default=None, help="monitor card (default: the shipped one)")
    p.add_argument("--paper-card", default=None, help="a paper-mode monitor card to compare")
    p.add_argument("--workers", type=int, default=2)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_main("propanom-operator-eval", lambda: _main(args))


def _main(args: argparse.Namespace) -> int:
    out = Path(args.out)
    data = out / "fresh"
    if not (data / "dataset.json").is_file():
        plan = study_data.class_plan(
            args.per_class * 24, args.seed, classes=list(range(1, catalog.N_CLASSES))
        ) + study_data.class_plan(args.nominal, args.seed + 1, classes=[0])
        study_data.build(data, plan, workers=args.workers)
    ds = Dataset.open(data)
    product = load_monitor(args.card)
    labels, _ = paired_labels(product, ds)
    report = {"seed": args.seed, "n_trials": ds.n_trials}
    monitors = {"product": product}
    if args.paper_card:
        monitors["paper"] = load_monitor(args.paper_card)
    scores = {}
    for name, mon in monitors.items():
        r = score(mon, ds, labels)
        scores[name] = r["operator"]
        np.save(out / f"states-{name}.npy", r.pop("states"))
        ops = r["operator"]
        (out / f"operator-{name}.md").write_text(ops.to_table())
        report[name] = {"operator": ops.to_dict(), "timestep": r["timestep"]}
        print(f"== {name}\n{ops.to_table()}")
        for k, v in r["timestep"].items():
            print(f"  per-timestep macro F1 vs {k}: {v['macro']['f1']:.3f}")
    if len(scores) > 1:
        table = side_by_side(scores)
        (out / "side-by-side.md").write_text(table + "\n")
        print(table)
    (out / "report.json").write_text(json.dumps(report, indent=1, default=json_default))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
