"""Training speed of ``sac_terl.py`` at each torch thread count, on a quiet and a busy machine.

Answers which ``--torch-threads`` default holds up when other work shares the cores. For each
load level (``--busy``: how many other processes keep a core busy, each a pure-Python spin loop
at ``--busy-nice``, started by this benchmark before the runs of that level and stopped after
them) and each thread count (``--threads``), ``sac_terl.py`` trains on dm_control/cheetah-run-v0
and its env steps per second over the update phase are read off TensorBoard's wall times, as
``bench_sac_speed.py`` does (its ``window`` and ``run_once``). Repeats are interleaved (every
level and count once, then again), and the table gives the median per cell and each count's
speed over one thread's at the same load.

The thread count goes only to ``--torch-threads`` (no OMP/MKL variables), as a user would set
it. The spinners are niced like the study and sweep jobs that share this project's machine;
``--busy-nice 0`` makes them equals.

Run, from the repository root (pause other long jobs first: they are load the table does not
name):

    python benchmarks/bench_threads.py [--busy 0 1 2] [--threads 1 2] [--steps 1000]
        [--learning-starts 1000] [--repeats 2] [--busy-nice 19] [--results FILE]

The table is printed and appended, with date, machine and command, to
``benchmarks/results/threads.md`` (or ``--results FILE``). The smallest run, e.g. ``--busy 0 1
--threads 1 2 --steps 150 --learning-starts 256 --repeats 1``, takes under a minute.
"""

from __future__ import annotations

import argparse
import datetime
import os
import shlex
import statistics
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from bench_sac_speed import (
    BATCH_SIZE,
    ENV_ID,
    LOG_EVERY,
    NEVER,
    ROOT,
    Contender,
    append_results,
    cpu_model,
    run_once,
    window,
)

RESULTS = ROOT / "benchmarks" / "results" / "threads.md"
SPIN = "import os, sys\nos.nice(int(sys.argv[1]))\nwhile True:\n    pass"


@contextmanager
def busy_cores(count: int, niceness: int) -> Iterator[None]:
    """``count`` processes that each keep one core busy at ``niceness``, for the block."""
    spinners = [subprocess.Popen([sys.executable, "-c", SPIN, str(niceness)]) for _ in range(count)]
    try:
        yield
    finally:
        for spinner in spinners:
            spinner.kill()
        for spinner in spinners:
            spinner.wait()


def sac_terl(threads: int, learning_starts: int) -> Contender:
    """``sac_terl.py`` with ``--torch-threads threads`` and nothing else changed."""
    script = [sys.executable, str(ROOT / "cleanrl_scripts" / "sac_terl.py")]
    flags = ["--env-id", ENV_ID, "--learning-starts", str(learning_starts)]
    flags += ["--batch-size", str(BATCH_SIZE), "--eval-every", NEVER, "--eval-episodes", "1"]
    flags += ["--checkpoint-every", NEVER, "--log-every", str(LOG_EVERY), "--output-dir", "."]
    flags += ["--run-name", "run", "--no-progress", "--torch-threads", str(threads)]
    return Contender(
        f"{threads} thread{'s' if threads > 1 else ''}",
        lambda total: [*script, f"--total-timesteps={total}", *flags],
        None,
    )


def table(busy: list[int], threads: list[int], sps: dict[tuple[int, int], list[float]]) -> str:
    """Median SPS per load and thread count, with each count over one thread's at that load."""
    lines = [
        "| other busy processes | torch threads | median SPS | runs | vs 1 thread |",
        "|---:|---:|---:|---|---:|",
    ]
    for load in busy:
        single = statistics.median(sps[load, 1]) if (load, 1) in sps else None
        for count in threads:
            runs = sps[load, count]
            median = statistics.median(runs)
            ratio = f"{median / single:.2f}x" if single else "-"
            spread = ", ".join(f"{value:.1f}" for value in runs)
            lines.append(f"| {load} | {count} | {median:.1f} | {spread} | {ratio} |")
    return "\n".join(lines)


def report(body: str, args: argparse.Namespace, span: tuple[int, int]) -> str:
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return (
        f"## {now}\n\n"
        f"- Machine: {len(os.sched_getaffinity(0))} CPU cores (`nproc`), `{cpu_model()}`, "
        f"load average {os.getloadavg()[0]:.2f} at the start\n"
        f"- torch {torch.__version__} on the CPU; sac_terl.py on {ENV_ID}, batch {BATCH_SIZE}, "
        f"learning_starts {args.learning_starts}, {args.steps} update steps per run, SPS over "
        f"TensorBoard steps {span[0]}..{span[1]}, median of {args.repeats} interleaved repeats\n"
        f"- Other busy processes: pure-Python spin loops at nice {args.busy_nice}\n"
        f"- Command: `{shlex.join(['python', *sys.argv])}`\n\n"
        f"{body}\n"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--busy", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=1000, help="update steps per run")
    parser.add_argument("--learning-starts", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--busy-nice", type=int, default=19)
    parser.add_argument("--results", type=Path, default=RESULTS)
    args = parser.parse_args()
    if min(args.busy) < 0 or min(args.threads) < 1 or args.repeats < 1:
        parser.error("--busy must be >= 0, --threads >= 1 and --repeats >= 1")
    if not 0 <= args.busy_nice <= 19:
        parser.error("--busy-nice must be in 0..19")
    threads = sorted(set(args.threads))
    span = window(args.learning_starts, args.steps)
    total = args.learning_starts + args.steps
    # Only --torch-threads sets the count: what a user who passes the flag gets.
    environment = {
        key: value
        for key, value in os.environ.items()
        if key not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")
    }
    sps: dict[tuple[int, int], list[float]] = {}
    for repeat in range(args.repeats):
        for load in args.busy:
            with busy_cores(load, args.busy_nice):
                for count in threads:
                    contender = sac_terl(count, args.learning_starts)
                    value = run_once(contender, total, span, environment)
                    sps.setdefault((load, count), []).append(value)
                    print(
                        f"repeat {repeat + 1}/{args.repeats}, {load} busy, {contender.name}: "
                        f"{value:.1f} SPS",
                        flush=True,
                    )
    text = report(table(args.busy, threads, sps), args, span)
    print(f"\n{text}")
    if not args.results.is_file():
        args.results.parent.mkdir(parents=True, exist_ok=True)
        args.results.write_text(
            "# sac_terl.py's speed by torch thread count, beside other busy processes\n\n"
            "Appended by `benchmarks/bench_threads.py` (its docstring says what is measured).\n"
        )
    append_results(text, args.results)


if __name__ == "__main__":
    main()
