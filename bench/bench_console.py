"""Benchmark of the live web console (propanom-console) on the one-process graph.

    .venv/bin/python bench/bench_console.py [--quick] [--json PATH]

Rows, measured in this run on this machine (the graph of bench_pipeline.py: sim -> detector
-> classifier, the shipped model, no monitor, so the console's share of the work is the
largest it gets):
- the graph's maximum real-time factor (rate 0, zero drops) with the console beside it
  (``propanom-pipeline --console``: page and Foxglove bridge, in a process of its own) and a
  headless Chromium showing the page, against the same graph without them, runs alternated so a
  change of load on the machine hits both; each factor is timed from the first sensor frame
  to the last classification of the first ``samples`` samples, the best of ``reps`` runs per
  side (the figure a quiet machine gives), and the median ratio of the pairs is said too;
  target: >= 95 % of the factor without;
- the same with the console process alone (no browser), which tells the console's share from
  the browser's (both share this machine's two cores with the graph);
- page update latency at 1x: in the page, the time a sample is drawn minus its sensor stamp
  (the sim stamps samples with the wall clock at 1x), read back from the page through
  selenium; target p99 <= 250 ms. Beside it, the graph's own sensor stamp to classification
  latency in the same run (its collector), which the page's figure includes.
Skipped (rows say so) where chromium or chromedriver is not installed.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import tempfile
from pathlib import Path

import numpy as np

from _table import Row, add_arguments, emit, row

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
#: A private ROS domain: a graph another process runs on the default one would count as a
#: subscriber and feed this graph its samples.
DOMAIN_ID = 119
MIN_SHARE = 0.95
MAX_P99_MS = 250.0


def _browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        options.add_argument(arg)
    options.add_argument("--window-size=1600,900")
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    driver.set_page_load_timeout(60)
    return driver


def _run(detector: Path, model: Path, rate: float, samples: int, driver=None, console_only=False):
    """One graph run; with ``driver`` the console runs beside the graph and the browser
    shows its page (``console_only``: the console, no browser). Returns (real-time factor,
    result, page latencies in s or None)."""
    import time

    import rclpy
    from rclpy.context import Context

    from propanom_classify.app.pipeline import Pipeline
    from propanom_console import node as console
    from propanom_sim import catalog
    from propanom_sim.ros import interfaces

    context = Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)  # another graph on domain 0 would join
    try:
        p = Pipeline(
            context,
            detector_file=detector,
            model_file=model,
            anomaly_class=21,
            seed=7,
            real_time_factor=rate,
        )
        latency = None
        try:
            if console_only or driver is not None:
                page = console.attach(p, port=0, foxglove_port=0)
            if driver is not None:
                driver.get(page.url)
                deadline = time.monotonic() + 30
                while not driver.execute_script("return window.__propanom.connected"):
                    if time.monotonic() > deadline:
                        raise TimeoutError("the page did not connect")
                    time.sleep(0.1)
            result = p.run(timeout_s=3600, stop_after=samples)
            if driver is not None:
                end = time.monotonic() + 10
                while time.monotonic() < end:  # the last samples reach the page
                    p.executor.spin_once(timeout_sec=0.02)
                    got = driver.execute_script("return window.__propanom.samples")
                    if got >= result.counts[interfaces.SENSORS.name]:
                        break
                latency = np.array(driver.execute_script("return window.__propanom.latency"))
        finally:
            p.close()
    finally:
        rclpy.try_shutdown(context=context)
    done = result.counts[interfaces.CLASSIFICATION.name]
    rtf = done * catalog.SAMPLE_PERIOD / result.stream_s
    return rtf, result, latency


def rows(quick: bool = True) -> list[Row]:
    """Max real-time factor with and without the console and a browser; page latency at 1x."""
    from bench_pipeline import _detector, _model
    from propanom_sim import catalog

    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        why = "skipped: no chromium/chromedriver (make install puts them there)"
        return [
            row("pipeline max real-time factor with the console and a browser", why, "—", None),
            row("console page update latency at 1x", why, "—", None),
        ]
    reps = 3 if quick else 5
    samples = 800 if quick else catalog.N_SAMPLES
    realtime = 60 if quick else 200  # samples at 1x: 0.46 s each
    with tempfile.TemporaryDirectory(prefix="bench-console-") as tmp:
        detector = _detector(Path(tmp) / "det.npz", 30 if quick else 200)
        model = _model(Path(tmp) / "model.pt", Path("models") / "propanom-lstm.pt")
        driver = _browser()
        try:
            _run(detector, model, 0.0, 200)  # warm-up: imports, numba, torch
            without, with_console, node_only = [], [], []
            for _ in range(reps):
                without.append(_run(detector, model, 0.0, samples)[0])
                with_console.append(_run(detector, model, 0.0, samples, driver)[0])
                node_only.append(_run(detector, model, 0.0, samples, console_only=True)[0])
            _, paced, latency = _run(detector, model, 1.0, realtime, driver)
        finally:
            driver.quit()
    best_without, best_with = max(without), max(with_console)
    share = best_with / best_without
    pairs = statistics.median(w / b for w, b in zip(with_console, without, strict=True))
    page_ms = latency[np.isfinite(latency)] * 1e3
    graph_ms = paced.stamp_latency_s[np.isfinite(paced.stamp_latency_s)] * 1e3
    p50, p99 = np.percentile(page_ms, 50), np.percentile(page_ms, 99)
    g50, g99 = np.percentile(graph_ms, 50), np.percentile(graph_ms, 99)
    runs = ", ".join(f"{w:.0f}/{b:.0f}" for w, b in zip(with_console, without, strict=True))
    alone = max(node_only) / best_without
    return [
        row(
            f"pipeline max real-time factor, console (page + Foxglove bridge) and headless "
            f"Chromium connected; first {samples} samples, best of {reps} alternated runs",
            f"{best_with:.0f}x ({share:.1%} of the factor without; median pair ratio "
            f"{pairs:.1%}; runs with/without {runs})",
            f"{best_without:.0f}x without the console",
            share,
            f">= {MIN_SHARE:.0%} of the factor without",
            share >= MIN_SHARE,
        ),
        row(
            "the same, the console process alone (no browser)",
            f"{max(node_only):.0f}x ({alone:.1%} of the factor without; runs "
            + ", ".join(f"{v:.0f}" for v in node_only)
            + ")",
            f"{best_without:.0f}x without the console",
            alone,
            f">= {MIN_SHARE:.0%} of the factor without",
            alone >= MIN_SHARE,
        ),
        row(
            f"console page update latency at 1x, sample stamp to drawn in the page "
            f"({len(page_ms)} samples)",
            f"p50 {p50:.0f} ms, p99 {p99:.0f} ms",
            f"the graph alone, stamp to classification: p50 {g50:.1f} ms, p99 {g99:.1f} ms",
            None,
            f"p99 <= {MAX_P99_MS:.0f} ms",
            p99 <= MAX_P99_MS,
        ),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    emit(rows(args.quick), args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
