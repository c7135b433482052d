"""Run every benchmark in bench/ (``make bench``) and print one table; ``--quick`` for short.

Each benchmark measures its baseline in the same run as the project figure. This runner runs
every ``bench_*.py`` here one after the other, each in a fresh process so none warms another's
caches, collects their rows as JSON (``bench_*.py --json PATH``) and prints one markdown table
and the machine; ``--write docs/benchmarks.md`` also writes that file. A failed benchmark is
named and makes the exit status 1; the rows of the others are still printed (nothing is
written then).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _table import REPO, Row, machine, machine_line, markdown

HERE = Path(__file__).resolve().parent
ORDER = ("bench_sim", "bench_generate", "bench_detector", "bench_classifier", "bench_pipeline")


def benches() -> list[str]:
    """Every ``bench_*.py`` here: those in ORDER first, in that order, then the rest by name."""
    found = {p.stem for p in HERE.glob("bench_*.py")}
    return [b for b in ORDER if b in found] + sorted(found - set(ORDER))


def run_one(name: str, quick: bool, timeout_s: float, tmp: Path) -> tuple[list[Row], str]:
    """The rows of one benchmark, run in its own process; ``([], why)`` when it fails."""
    out = tmp / f"{name}.json"
    log = tmp / f"{name}.log"
    cmd = [sys.executable, str(HERE / f"{name}.py"), "--json", str(out)]
    cmd += ["--quick"] if quick else []
    with log.open("w") as f:
        # Its own session, so a timeout stops what it started too (a LocalCluster's workers).
        proc = subprocess.Popen(
            cmd, cwd=REPO, stdout=f, stderr=subprocess.STDOUT, start_new_session=True
        )
        try:
            rc = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            rc = None
    if rc != 0 or not out.is_file():
        tail = "\n".join(log.read_text(errors="replace").splitlines()[-25:])
        why = f"timed out after {timeout_s:.0f} s" if rc is None else f"exit status {rc}"
        return [], f"{why}; last lines of its output:\n{tail}"
    try:
        rows = json.loads(out.read_text())
    except json.JSONDecodeError as e:
        return [], f"unreadable rows: {e}"
    return rows, ""


def document(table: str, m: dict[str, str], quick: bool, timings: dict[str, float]) -> str:
    """docs/benchmarks.md: title, how to reproduce, machine, table."""
    mode = "quick mode (`--quick`)" if quick else "full mode"
    took = ", ".join(f"{name} {s:.0f}" for name, s in timings.items())
    return f"""# Benchmarks

The latest run of every benchmark in `bench/`, written by `bench/run.py` (do not edit by
hand). Each ratio is the project's figure over its baseline, both measured in the same run
on the same machine, oriented so that > 1 means the project is better; "—" where a bench
measures no baseline and is checked against its target only. ✓ / ✗: the target met / missed
by the measured value. Each bench's docstring says what its rows time.

## Reproduce

```bash
make bench                      # = .venv/bin/python bench/run.py --quick --write docs/benchmarks.md
.venv/bin/python bench/run.py   # full mode (longer runs), prints the table only
.venv/bin/python bench/bench_sim.py --quick   # one benchmark on its own
```

## Machine

- CPU: {m["cpu"]}
- cores: {m["cores"]}
- RAM: {m["ram"]}
- OS: {m["os"]}
- Python {m["python"]}; {m["packages"]}
- load average at the start: {m["load"]} (1, 5, 15 min)

## Results

{mode}, {m["date"]}, commit {m["commit"]}.
Seconds per benchmark (its whole process): {took}.

{table}
"""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the short mode (make bench)")
    parser.add_argument("--write", type=Path, default=None, help="write the results here")
    parser.add_argument("--timeout", type=float, default=900.0, help="per benchmark, s")
    names = benches()
    parser.add_argument("only", nargs="*", help=f"only these of {', '.join(names)}")
    args = parser.parse_args(argv)
    if args.write and args.only:
        parser.error("--write keeps the whole table: run every benchmark (no names) to write it")
    unknown = sorted(set(args.only) - set(names))
    if unknown:
        parser.error(f"unknown benchmark(s): {', '.join(unknown)}")
    m = machine()
    rows: list[Row] = []
    failed: dict[str, str] = {}
    timings: dict[str, float] = {}
    start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="bench-run-") as tmp:
        for name in args.only or names:
            t0 = time.monotonic()
            print(f"{name} ...", end=" ", file=sys.stderr, flush=True)
            got, why = run_one(name, args.quick, args.timeout, Path(tmp))
            timings[name] = time.monotonic() - t0
            print(
                f"{'FAILED' if why else 'ok'} ({timings[name]:.0f} s)", file=sys.stderr, flush=True
            )
            if why:
                failed[name] = why
            rows += got
    total = time.monotonic() - start
    table = markdown(rows)
    print(f"\n{table}\n\nmachine: {machine_line(m)}; total {total:.0f} s")
    for name, why in failed.items():
        print(f"\nFAILED: {name}: {why}", file=sys.stderr)
    if failed:
        print(f"\nfailed: {', '.join(failed)}", file=sys.stderr)
        if args.write:
            print(f"not writing {args.write}: a benchmark failed", file=sys.stderr)
        return 1
    if args.write:
        args.write.write_text(document(table, m, args.quick, timings))
        print(f"wrote {args.write}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
