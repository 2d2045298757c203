"""Start-up time of `dft --help` and of every command's `--help` against the baseline
``python -c "import numpy, pandas, typer, rich"`` (target <= 1.5x), and the peak RSS of `dft --help`.

    .venv/bin/python benchmarks/bench_startup.py [--repeats 5] [--limit 1.5]

Each timing is the best of ``--repeats`` fresh processes (wall time from spawn to exit); the RSS is the
child's own ``ru_maxrss`` (``os.wait4``). Exits 1 when a ratio exceeds ``--limit``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

BASELINE = [sys.executable, "-c", "import numpy, pandas, typer, rich"]


def run_once(argv: list[str]) -> tuple[float, int]:
    """(wall s, peak RSS in MiB) of one run of ``argv``; raises when it fails."""
    start = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} exited {proc.returncode}: {proc.stderr.read().decode()}")
    return wall, usage.ru_maxrss // 1024


def best(argv: list[str], repeats: int) -> tuple[float, int]:
    """Best wall time and the largest peak RSS over ``repeats`` runs."""
    runs = [run_once(argv) for _ in range(repeats)]
    return min(w for w, _ in runs), max(r for _, r in runs)


def command_names() -> list[str]:
    """The top-level commands of the `dft` app."""
    import typer
    from dft_cli.main import app

    return sorted(typer.main.get_command(app).commands)  # type: ignore[attr-defined]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--limit", type=float, default=1.5, help="Largest accepted ratio to the baseline.")
    args = parser.parse_args()
    dft = str(Path(sys.executable).with_name("dft"))
    base, base_rss = best(BASELINE, args.repeats)
    print(f"baseline (import numpy, pandas, typer, rich): {base * 1000:.0f} ms, peak RSS {base_rss} MiB")
    failed = False
    for label, argv in [("dft --help", [dft, "--help"])] + [
        (f"dft {name} --help", [dft, name, "--help"]) for name in command_names()
    ]:
        wall, rss = best(argv, args.repeats)
        ratio = wall / base
        verdict = "PASS" if ratio <= args.limit else "FAIL"
        failed |= verdict == "FAIL"
        print(f"{label:<28} {wall * 1000:7.0f} ms  {ratio:5.2f}x  peak RSS {rss:4d} MiB  {verdict}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
