"""Run every benchmark in bench/ (``make bench``); ``--quick`` for the short mode.

Each benchmark measures its own baseline in the same run and prints its own table; this
runner runs them one after the other in fresh processes so none warms another's caches.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

BENCHES = ("bench_sim", "bench_generate", "bench_detector", "bench_classifier", "bench_pipeline")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("only", nargs="*", help="run only these benchmarks")
    args = parser.parse_args(argv)
    here = Path(__file__).parent
    failed = []
    for name in args.only or BENCHES:
        print(f"\n## {name}", flush=True)
        start = time.monotonic()
        cmd = [sys.executable, str(here / f"{name}.py"), *(["--quick"] if args.quick else [])]
        if subprocess.run(cmd, check=False).returncode:
            failed.append(name)
        print(f"({name}: {time.monotonic() - start:.0f} s)", flush=True)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
