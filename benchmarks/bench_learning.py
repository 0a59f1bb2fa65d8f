"""Learning benchmark: sac.py against sac_terl.py, several tasks and seeds, curves and a table.

Runs every (script, task, seed) as a subprocess, ``--workers`` at a time, each pinned to one
torch thread so that concurrent runs do not fight over the cores. A run that already finished
(its ``summary.json`` exists) is skipped; one that was interrupted resumes from its checkpoint.
Then writes the evaluation-return curves (mean and 90% CI over seeds) as PNG/SVG and a Markdown
table of final evaluation returns into ``benchmarks/results/``.

    python benchmarks/bench_learning.py --steps 50000 --seeds 1 2 3 --workers 2

The runs are kept under ``benchmarks/runs/learning/`` (ignored by git) for the analysis tools.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from terl_wrappers.analysis.plots import plot_learning_curves
from terl_wrappers.analysis.runs import find_runs
from terl_wrappers.analysis.stats import mean_ci

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "cleanrl_scripts"
RESULTS = ROOT / "benchmarks" / "results"


def run_one(script: str, env_id: str, seed: int, args: argparse.Namespace) -> Path:
    task = env_id.split("/")[-1].removesuffix("-v0")
    run_name = f"{task}__{script}__seed{seed}"
    folder = Path(args.output_dir) / run_name
    if (folder / "summary.json").exists():
        return folder
    command = [
        sys.executable,
        str(SCRIPTS / f"{script}.py"),
        "--env-id", env_id,
        "--seed", str(seed),
        "--total-timesteps", str(args.steps),
        "--eval-every", str(args.eval_every),
        "--checkpoint-every", str(args.eval_every),
        "--output-dir", str(args.output_dir),
        "--run-name", run_name,
        "--torch-threads", "1",
        "--no-progress",
        *(["--learning-starts", str(args.learning_starts)] if args.learning_starts else []),
        *(["--eval-episodes", str(args.eval_episodes)] if args.eval_episodes else []),
    ]  # fmt: skip
    if (folder / "checkpoint.pt").exists():
        command.append("--resume")
    log = folder.with_suffix(".log")
    folder.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a") as out:
        subprocess.run(command, check=True, stdout=out, stderr=subprocess.STDOUT)
    return folder


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scripts", nargs="+", default=["sac", "sac_terl"])
    parser.add_argument(
        "--env-ids",
        nargs="+",
        default=["dm_control/cheetah-run-v0", "dm_control/walker-walk-v0"],
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--output-dir", default=str(ROOT / "benchmarks" / "runs" / "learning"))
    parser.add_argument(
        "--results-dir", default=str(RESULTS), help="where learning.md and the curves go"
    )
    parser.add_argument("--learning-starts", type=int, help="the scripts' (default: theirs)")
    parser.add_argument("--eval-episodes", type=int, help="the scripts' (default: theirs)")
    args = parser.parse_args(argv)
    results = Path(args.results_dir)

    jobs = [(s, e, seed) for seed in args.seeds for e in args.env_ids for s in args.scripts]
    started = datetime.datetime.now(datetime.UTC)
    with ThreadPoolExecutor(args.workers) as pool:
        for folder in pool.map(lambda job: run_one(*job, args), jobs):
            print(f"done: {folder.name}", flush=True)

    runs = find_runs(args.output_dir, needs="summary.json")
    figure = plot_learning_curves(args.output_dir, results / "learning_curves")
    rows = []
    for env_id in args.env_ids:
        for script in args.scripts:
            finals = [
                json.loads((r.folder / "summary.json").read_text())["eval_return_mean"]
                for r in runs
                if r.env_id == env_id and r.method == script
            ]
            mean, half = mean_ci(finals, 0.90)
            per_seed = ", ".join(f"{x:.0f}" for x in finals)
            rows.append(f"| {env_id} | {script} | {mean:.1f} ± {half:.1f} | {per_seed} |")
    command = shlex.join([sys.executable.rsplit("/", 1)[-1], *sys.argv])
    report = "\n".join(
        [
            f"## Learning benchmark, {started:%Y-%m-%d %H:%M} UTC",
            "",
            f"- Machine: {os.cpu_count()} CPU cores ({platform.processor() or platform.machine()}),"
            f" {args.workers} runs at a time, 1 torch thread each.",
            f"- Command: `{command}`",
            f"- {args.steps} env steps per run, evaluation every {args.eval_every} steps "
            f"({args.eval_episodes or 10} deterministic episodes).",
            f"- Curves: {', '.join(p.name for p in figure)}",
            "",
            "| task | script | final eval return (mean ± 90% CI over seeds) | per seed |",
            "|---|---|---|---|",
            *rows,
            "",
        ]
    )
    results.mkdir(parents=True, exist_ok=True)
    with (results / "learning.md").open("a") as f:
        f.write(report + "\n")
    print(report)


if __name__ == "__main__":
    main()
