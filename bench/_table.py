"""Shared by the benches: the row format, the markdown table, JSON output, the machine.

A row is a dict with ``what`` (str), ``project`` and ``baseline`` (str, with units; the
baseline cell or ``what`` says what the baseline is), ``ratio`` (project / baseline oriented
so that > 1 means the project is better; None where no baseline is measured), ``target``
(str) and ``met`` (bool, or None where the target is not a pass/fail figure).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import platform
import subprocess
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

Row = dict[str, Any]
COLUMNS = ("what", "this project", "baseline", "ratio", "target")
REPO = Path(__file__).resolve().parent.parent


def row(
    what: str,
    project: str,
    baseline: str,
    ratio: float | None,
    target: str = "—",
    met: bool | None = None,
) -> Row:
    """One table row; a non-finite ratio is stored as None."""
    if ratio is not None and not math.isfinite(ratio):
        ratio = None
    return {
        "what": what,
        "project": project,
        "baseline": baseline,
        "ratio": None if ratio is None else float(ratio),
        "target": target,
        "met": None if met is None else bool(met),
    }


def div(a: float, b: float) -> float | None:
    """``a / b``, None where ``b`` is 0 or either is not finite."""
    return a / b if b and math.isfinite(a) and math.isfinite(b) else None


def fmt_ratio(ratio: float | None) -> str:
    """``25x``, ``1.57x``; ``—`` for None."""
    if ratio is None:
        return "—"
    return f"{ratio:.0f}x" if ratio >= 10 else f"{ratio:.2f}x"


def _cells(r: Row) -> list[str]:
    mark = {True: " ✓", False: " ✗ (missed)", None: ""}[r.get("met")]
    cells = [r["what"], r["project"], r["baseline"], fmt_ratio(r["ratio"]), r["target"] + mark]
    return [str(c).replace("|", "\\|") for c in cells]


def markdown(rows: list[Row]) -> str:
    """The rows as one markdown table, columns padded to line up in a terminal."""
    body = [list(COLUMNS), *(_cells(r) for r in rows)]
    widths = [max(len(line[i]) for line in body) for i in range(len(COLUMNS))]
    right = {3}  # the ratio column

    def line(cells: list[str]) -> str:
        padded = (
            c.rjust(w) if i in right else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        )
        return "| " + " | ".join(padded) + " |"

    dashes = ["-" * (w + 1) + ":" if i in right else "-" * (w + 2) for i, w in enumerate(widths)]
    rule = "|" + "|".join(dashes) + "|"
    return "\n".join([line(body[0]), rule, *(line(c) for c in body[1:])])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--quick`` and ``--json PATH``, the options bench/run.py passes to every bench."""
    parser.add_argument("--quick", action="store_true", help="the short mode of make bench")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")


def emit(rows: list[Row], json_path: Path | None = None) -> None:
    """Print the rows as a table; write them as JSON to ``json_path`` if given."""
    print(markdown(rows), flush=True)
    if json_path is not None:
        json_path.write_text(json.dumps(rows, indent=1, ensure_ascii=False) + "\n")


def main(rows: Callable[[bool], list[Row]], doc: str, argv: list[str] | None = None) -> int:
    """The command line of a bench with no options of its own: ``--quick``, ``--json``."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    emit(rows(args.quick), args.json)
    return 0


def _version(package: str) -> str:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "not installed"


def _cpu_model() -> str:
    """Model name and the vector extensions the benches care about (numba, bf16)."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        for text in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = text.partition(":")
            if key.strip() == "model name":
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
                break
    except OSError:
        pass
    wanted = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")
    have = [f for f in wanted if f in flags]
    return f"{model} ({', '.join(have)})" if have else model


def _ram_gib() -> float | None:
    try:
        for text in Path("/proc/meminfo").read_text().splitlines():
            if text.startswith("MemTotal:"):
                return int(text.split()[1]) / 2**20
    except OSError:
        pass
    return None


def _os() -> str:
    try:
        for text in Path("/etc/os-release").read_text().splitlines():
            if text.startswith("PRETTY_NAME="):
                name = text.split("=", 1)[1].strip().strip('"')
                return f"{name}, {platform.system()} {platform.release()}"
    except OSError:
        pass
    return platform.platform()


def _git(*args: str) -> str:
    out = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=False)
    return out.stdout.strip() if out.returncode == 0 else ""


def commit(ignore: str = "docs/benchmarks.md") -> str:
    """Short commit of the checkout, marked when tracked or new files differ from it
    (``ignore``, the file the runner writes, does not count)."""
    head = _git("rev-parse", "--short=12", "HEAD") or "unknown"
    dirty = _git("status", "--porcelain", "--", ".", f":(exclude){ignore}")
    return f"{head} (with uncommitted changes)" if dirty else head


def machine() -> dict[str, str]:
    """What the numbers ran on: CPU, cores, RAM, OS, Python, key packages, date, commit."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    ram = _ram_gib()
    return {
        "cpu": _cpu_model(),
        "cores": f"{os.cpu_count()} logical CPUs ({usable} usable by this process)",
        "ram": f"{ram:.1f} GiB" if ram is not None else "unknown",
        "os": _os(),
        "python": platform.python_version(),
        "packages": ", ".join(f"{p} {_version(p)}" for p in ("torch", "numba", "numpy")),
        "load": "{:.1f} {:.1f} {:.1f}".format(*os.getloadavg()),
        "date": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": commit(),
    }


def machine_line(m: dict[str, str]) -> str:
    """The machine on one line."""
    return (
        f"{m['cpu']}, {m['cores']}, {m['ram']} RAM, {m['os']}, Python {m['python']}, "
        f"{m['packages']}; load average {m['load']} at the start; {m['date']}; commit {m['commit']}"
    )
