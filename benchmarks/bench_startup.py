"""Start-up time: wall time of ``terl --help``, the scripts' ``--help``, ``import terl_wrappers``.

Each command is a fresh interpreter, run ``--repeats`` times in rounds (every command once per
round, so that a change of the machine's load hits them all alike); the median, min and max wall
time of each are printed as a Markdown table. ``import torch`` is measured beside them: the
scripts import torch themselves, so it is the floor of their start-up. ``--importtime`` also runs
each command once under ``python -X importtime`` and lists the imports that took longest
(cumulative, as imported at the top level or by a ``terl_wrappers`` module).

Run from the repository root::

    python benchmarks/bench_startup.py --repeats 7 --importtime
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def cpu_name() -> str:
    """The CPU's model name (Linux), else what :mod:`platform` knows."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def terl_command() -> list[str]:
    """The ``terl`` console script beside this interpreter, else ``-m terl_wrappers.cli``."""
    script = Path(sys.executable).parent / "terl"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "terl_wrappers.cli"]


def commands() -> dict[str, list[str]]:
    """What is timed, by the label the table shows."""
    python = sys.executable
    return {
        "python -c pass": [python, "-c", "pass"],
        "python -c 'import torch'": [python, "-c", "import torch"],
        "python -c 'import terl_wrappers'": [python, "-c", "import terl_wrappers"],
        "terl --help": [*terl_command(), "--help"],
        "terl sweep run --help": [*terl_command(), "sweep", "run", "--help"],
        "python cleanrl_scripts/sac.py --help": [python, "cleanrl_scripts/sac.py", "--help"],
        "python cleanrl_scripts/sac_terl.py --help": [
            python,
            "cleanrl_scripts/sac_terl.py",
            "--help",
        ],
    }


def wall_time(command: list[str], env: dict[str, str]) -> float:
    """Seconds from start to exit of ``command`` (its output discarded; it must succeed)."""
    start = time.perf_counter()
    subprocess.run(command, cwd=REPO, env=env, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def slowest_imports(command: list[str], env: dict[str, str], top: int) -> list[tuple[float, str]]:
    """The ``top`` slowest imports of one run under ``-X importtime``: (seconds, module)."""
    # A console script is a Python file: run it with this interpreter to pass -X importtime.
    script = command[1:] if command[0] == sys.executable else command
    argv = [sys.executable, "-X", "importtime", *script]
    result = subprocess.run(
        argv, cwd=REPO, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    rows = []
    for line in result.stderr.decode().splitlines():
        if not line.startswith("import time:") or "cumulative" in line:
            continue
        _, cumulative, name = line.removeprefix("import time:").split("|")
        depth = (len(name) - len(name.lstrip()) - 1) // 2  # "| " then two spaces a level
        module = name.strip()
        # Top-level imports, and what the package's own modules import directly.
        if depth == 0 or module.startswith("terl_wrappers"):
            rows.append((int(cumulative) / 1e6, "  " * depth + module))
    return sorted(rows, reverse=True)[:top]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="runs of each command (7)")
    parser.add_argument("--importtime", action="store_true", help="also list the slowest imports")
    parser.add_argument("--top", type=int, default=12, help="imports listed per command (12)")
    args = parser.parse_args()
    if args.repeats < 1 or args.top < 1:
        parser.error("--repeats and --top must be positive")

    env = dict(os.environ)
    if "MUJOCO_GL" not in env and not env.get("DISPLAY"):
        env["MUJOCO_GL"] = "egl"  # as the package chooses, so that every run renders alike
    todo = commands()
    times: dict[str, list[float]] = {label: [] for label in todo}
    for _ in range(args.repeats):
        for label, command in todo.items():
            times[label].append(wall_time(command, env))

    load = " ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"- Date: {datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC")
    print(
        f"- Machine: {os.cpu_count()} CPU cores, {cpu_name()}, "
        f"Python {platform.python_version()}; load average {load} at the end"
    )
    print(f"- Command: `python benchmarks/bench_startup.py --repeats {args.repeats}`\n")
    print("| command | median | min | max |\n|---|---|---|---|")
    for label, values in times.items():
        print(
            f"| `{label}` | {statistics.median(values):.2f} s | {min(values):.2f} s "
            f"| {max(values):.2f} s |"
        )
    if args.importtime:
        for label, command in todo.items():
            print(f"\nSlowest imports of `{label}` (cumulative seconds, one run):\n\n```")
            for seconds, module in slowest_imports(command, env, args.top):
                print(f"{seconds:7.2f}  {module}")
            print("```")


if __name__ == "__main__":
    main()
