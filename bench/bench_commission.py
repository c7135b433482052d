"""Benchmark of commissioning: the shipped monitor re-based on a vehicle's 20 nominal runs,
against the same monitor's refit of its detector from the twin (what loading a card costs on a
machine without its cache), measured in the same run.

    .venv/bin/python bench/bench_commission.py [--quick] [--json PATH]

Target (issue 20): commissioning in <= 15 minutes on 2 cores, without retraining. ``--quick``
commissions a card with a 48-run detector recipe and 40 calibration runs (a tenth), so its row
is a projection of the full one by the runs it simulates.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

from _table import REPO, Row, main, row

os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def rows(quick: bool = True) -> list[Row]:
    from propanom_classify.commissioning import CALIB_TRIALS, commission
    from propanom_classify.monitor import DEFAULT_CARD, fitted_detector, load_monitor
    from propanom_sim import sample_settings, simulate
    from propanom_sim.twin.design import DEFAULT_DESIGN

    vehicle = DEFAULT_DESIGN.perturbed(31337)
    runs = [simulate(sample_settings(0, 77000 + i, design=vehicle)) for i in range(20)]
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["PROPANOM_CACHE"] = tmp  # a cold cache: nothing fitted before
        card = json.loads(DEFAULT_CARD.read_text())
        n_seeds = len(card["detector"]["nominal_seeds"])
        scale = 10 if quick else 1
        card["detector"]["nominal_seeds"] = card["detector"]["nominal_seeds"][: n_seeds // scale]
        card["model"] = str(REPO / "models" / card["model"])
        card["band"]["file"] = str(REPO / "models" / card["band"]["file"])
        path = Path(tmp) / "card.json"
        path.write_text(json.dumps(card))
        t0 = time.perf_counter()
        fitted_detector(card["detector"], say=lambda _: None)
        t_refit = time.perf_counter() - t0
        base = load_monitor(path, say=lambda _: None)
        t0 = time.perf_counter()
        commission(runs, base, calib_trials=CALIB_TRIALS // scale, say=lambda _: None)
        t_commission = time.perf_counter() - t0
    minutes = t_commission * scale / 60
    note = " (projected from a tenth of the twin runs)" if quick else ""
    return [
        row(
            f"commission the shipped monitor on 20 nominal runs{note}",
            f"{minutes:.1f} min",
            f"{t_refit * scale / 60:.1f} min: refit its detector from the twin (cold cache)",
            t_commission / t_refit,
            "<= 15 min on 2 cores, no retraining",
            minutes <= 15,
        )
    ]


if __name__ == "__main__":
    raise SystemExit(main(rows, __doc__))
