"""``terl sweep report``: evaluate every finished run, then the paper's tables and figures.

For each finished run (its ``summary.json`` exists), one evaluation job
(:mod:`terl_wrappers.experiments.evaluation`) runs on the sweep's backend: the robustness grid
into ``report/robustness/<run>.csv`` and compressibility into ``report/compression/<run>.csv``.
Those jobs are recorded, retried and resumed like training runs; a run evaluated before with
the same settings is not evaluated again (a run trained again is). Then, in ``report/``:

* ``robustness.csv``, ``compression.csv``: every run's rows, merged;
* ``predictability.csv``: bits per step of every run's held-out evaluation actions under its
  own predictor and one shared predictor per task
  (:func:`~terl_wrappers.analysis.predictability.measure_predictability`);
* ``smoothness.csv``: the smoothness measures of every episode of every run's final evaluation
  (:func:`~terl_wrappers.analysis.smoothness.measure_smoothness`, read from the runs'
  ``eval_trajectories.npz``; a run whose file cannot be read is left out and named);
* ``tables.md``: scores, performance kept under each perturbation, compressibility, smoothness
  (:func:`~terl_wrappers.analysis.tables.write_tables`), and bits per step;
* figures (PNG and SVG): ``learning_curves``, ``robustness``, ``compression``, ``smoothness``
  and ``actions_<task>`` per task (:mod:`~terl_wrappers.analysis.plots`), and
  ``gait_<task>.png``, a filmstrip of one policy per method
  (:func:`~terl_wrappers.analysis.video.filmstrip`);
* ``README.md``: what was run (sweep file, grid, commands, date, machine), which runs are
  missing, the figures and the tables.
"""

from __future__ import annotations

import json
import os
import platform
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path

from terl_wrappers.analysis.runs import POLICY_FILE
from terl_wrappers.experiments.backends import Job
from terl_wrappers.experiments.evaluation import settings_json
from terl_wrappers.experiments.flags import flag_tokens
from terl_wrappers.experiments.runner import (
    SUMMARY,
    Backend,
    JobPlan,
    SweepResult,
    forwarded_env,
    run_jobs,
    sweep_status,
)
from terl_wrappers.experiments.spec import RunSpec, SweepSpec
from terl_wrappers.experiments.state import SweepState, driver_lock, now
from terl_wrappers.io import UnreadableFileError, atomic_write_text, load_torch_file

EVALUATION_MODULE = "terl_wrappers.experiments.evaluation"


def finished_runs(spec: SweepSpec) -> list[RunSpec]:
    """The sweep's runs whose training finished (``summary.json`` written)."""
    return [run for run in spec.runs() if (spec.runs_dir / run.name / SUMMARY).is_file()]


def _evaluation_plan(spec: SweepSpec, run: RunSpec, state: SweepState) -> JobPlan:
    report = spec.report_dir.resolve()
    robustness = report / "robustness" / f"{run.name}.csv"
    compression = report / "compression" / f"{run.name}.csv"
    measure = spec.compression.includes(run.env_id)
    args = [
        str(spec.runs_dir.resolve() / run.name),
        "--settings",
        settings_json(spec.evaluation, spec.compression),
        "--robustness",
        str(robustness),
    ]
    if measure:
        args += ["--compression", str(compression)]
    job = Job(
        section="evaluations",
        name=run.name,
        args=tuple(args),
        log=spec.logs_dir.resolve() / f"{run.name}.evaluation.log",
        module=EVALUATION_MODULE,
        cpus=1,
        env=forwarded_env(),
    )
    outputs = [robustness, compression] if measure else [robustness]
    summary = spec.runs_dir / run.name / SUMMARY

    def trained() -> str:
        # Which training it evaluates: a run trained again (its folder deleted) has a new one.
        return str(summary.stat().st_mtime_ns)

    def same_settings() -> bool:
        record = state.data["evaluations"].get(run.name, {})
        return record.get("command") == job.command() and record.get("trained") == trained()

    def is_done() -> bool:
        finished = state.status("evaluations", run.name) == "done"
        return finished and same_settings() and all(p.is_file() for p in outputs)

    def prepare() -> tuple[Job, bool]:
        # An interrupted evaluation of the same policy with the same settings resumes its CSV;
        # otherwise it starts afresh (the old rows would mix into the tables).
        resumed = same_settings() and robustness.is_file()
        state.job("evaluations", run.name)["trained"] = trained()
        if not resumed:
            robustness.unlink(missing_ok=True)
            compression.unlink(missing_ok=True)
        return job, resumed

    def hopeless(resumed: bool) -> str | None:
        policy = spec.runs_dir / run.name / POLICY_FILE
        try:
            load_torch_file(policy, what="policy file")
        except (FileNotFoundError, UnreadableFileError) as err:
            return (
                f"{err}; no attempt can evaluate it. Train the run again (delete its folder and "
                "run `terl sweep run`), then report with --retry-failed"
            )
        return None

    return JobPlan(
        job, is_done, prepare, produced=lambda: all(p.is_file() for p in outputs), hopeless=hopeless
    )


def merge_csvs(parts: Sequence[Path], output: Path) -> Path | None:
    """Concatenate CSVs with one header into ``output`` (atomically); ``None`` if no parts.

    Raises:
        ValueError: If two parts have different headers.
    """
    header: str | None = None
    rows: list[str] = []
    for part in parts:
        lines = part.read_text().splitlines()
        if not lines:
            continue
        if header is not None and lines[0] != header:
            raise ValueError(f"{part}: header {lines[0]!r} differs from {header!r}")
        header = lines[0]
        rows += [line for line in lines[1:] if line]
    if header is None:
        return None
    atomic_write_text(output, "\n".join([header, *rows]) + "\n")
    return output


def machine_description() -> str:
    """CPU count and model, OS, Python and torch versions, for the report's header."""
    import torch

    model = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    gpu = f", GPU: {torch.cuda.get_device_name(0)}" if torch.cuda.is_available() else ", no GPU"
    return (
        f"{os.cpu_count()} CPU cores ({model}){gpu}; {platform.system()}, "
        f"Python {platform.python_version()}, torch {torch.__version__}"
    )


def _smoothness(spec: SweepSpec, runs: Sequence[RunSpec]) -> tuple[Path | None, str]:
    """``report/smoothness.csv`` of the runs' final evaluations (``None`` without rows), and a
    sentence naming the runs left out (empty if none)."""
    from terl_wrappers.analysis.smoothness import measure_smoothness, read_smoothness

    left_out: list[str] = []
    try:
        path = measure_smoothness(
            [spec.runs_dir / r.name for r in runs],
            spec.report_dir / "smoothness.csv",
            on_bad_run=lambda run, err: left_out.append(f"{run.run} ({err})"),
        )
    except (FileNotFoundError, ValueError) as err:  # no run has eval_trajectories.npz
        return None, f"Smoothness not measured: {err}."
    note = f"Smoothness: left out {'; '.join(left_out)}." if left_out else ""
    return (path if read_smoothness(path) else None), note


def _figures(
    spec: SweepSpec,
    runs: Sequence[RunSpec],
    robustness: Path | None,
    compression: Path | None,
    smoothness: Path | None = None,
) -> list[tuple[str, Path]]:
    from terl_wrappers.analysis.plots import (
        plot_action_trajectories,
        plot_compression,
        plot_learning_curves,
        plot_robustness,
        plot_smoothness,
    )
    from terl_wrappers.analysis.robustness_store import BASELINE, read_results
    from terl_wrappers.analysis.runs import task_label, task_name
    from terl_wrappers.analysis.video import filmstrip

    report = spec.report_dir
    folders = [spec.runs_dir / run.name for run in runs]
    figures = [("Learning curves", plot_learning_curves(folders, report / "learning_curves")[0])]
    if robustness is not None and any(r.perturbation != BASELINE for r in read_results(robustness)):
        figures.append(("Robustness", plot_robustness(robustness, report / "robustness")[0]))
    if compression is not None:
        figures.append(
            ("Compressibility", plot_compression(compression, report / "compression")[0])
        )
    if smoothness is not None:
        figures.append(("Smoothness", plot_smoothness(smoothness, report / "smoothness")[0]))
    for env_id in dict.fromkeys(run.env_id for run in runs):
        task = task_name(env_id)
        of_task = [run for run in runs if run.env_id == env_id]
        folders = [spec.runs_dir / run.name for run in of_task]
        path = plot_action_trajectories(folders, report / f"actions_{task}")[0]
        figures.append((f"Actions, {task_label(task)}", path))
        # One row per method: its lowest seed's policy, so the gaits compare at a glance.
        first = {}
        for run in sorted(of_task, key=lambda r: r.seed):
            first.setdefault(run.method, spec.runs_dir / run.name)
        gait = filmstrip(list(first.values()), report / f"gait_{task}.png")
        figures.append((f"Gait, {task_label(task)}", gait))
    return figures


def _readme(
    spec: SweepSpec,
    state: SweepState,
    runs: Sequence[RunSpec],
    evaluated: Sequence[RunSpec],
    figures: Sequence[tuple[str, Path]],
    tables: Path,
    argv: Sequence[str],
) -> str:
    grid = spec.runs()
    names = {run.name for run in runs}
    missing = [run.name for run in grid if run.name not in names]
    failed = [name for name, rec in state.data["runs"].items() if rec["status"] == "failed"]
    ev = spec.evaluation
    levels = "; ".join(
        f"{name}: {', '.join(f'{v:g}' for v in values)}"
        for name, values in ev.perturbations.items()
    )
    co = spec.compression
    source = f"`{spec.source.as_posix()}`" if spec.source is not None else "(none)"
    flags = " ".join(shlex.quote(t) for k, v in spec.args.items() for t in flag_tokens(k, v))
    lines = [
        f"# Sweep report: {spec.name}",
        "",
        f"Generated {now().replace('T', ' ').replace('+00:00', ' UTC')} by",
        "",
        "```text",
        shlex.join(["terl", *argv]),
        "```",
        "",
        f"- Machine: {machine_description()}.",
        f"- Sweep file: {source}; methods {', '.join(spec.methods)}; tasks "
        f"{', '.join(spec.tasks)}; seeds {', '.join(map(str, spec.seeds))}.",
        f"- Training flags of every run: `{flags}`"
        + (
            f" (plus {len(spec.overrides)} override(s) in the sweep file)."
            if spec.overrides
            else "."
        ),
        f"- Runs finished: {len(runs)} of {len(grid)}; evaluated: {len(evaluated)}."
        + (f" Not finished: {', '.join(missing)}." if missing else "")
        + (f" Failed: {', '.join(failed)}." if failed else ""),
        f"- Robustness: {ev.episodes} episode(s) per level"
        + (f", at most {ev.max_episode_steps} steps" if ev.max_episode_steps else "")
        + f", reset seeds from {ev.seed}; {levels or 'no perturbations'}.",
        f"- Compressibility: {co.algorithm}, rounded to {co.decimals} decimal(s), "
        + (
            f"{co.rollout_episodes} rollout episode(s) per run"
            if co.rollout_episodes
            else "each run's final evaluation episodes"
        )
        + (f"; tasks left out: {', '.join(co.exclude_tasks)}." if co.exclude_tasks else "."),
        "",
        "Sweep commands (from the state file):",
        "",
    ]
    for inv in state.data["invocations"]:
        end = f"ended {inv['finished']}" if inv["finished"] else "stopped before it ended"
        lines.append(
            f"- `{shlex.join(['terl', *inv['argv']])}` ({inv['backend']} backend): "
            f"started {inv['started']}, {end}"
        )
    lines += ["", "## Figures", ""]
    for title, path in figures:
        lines += [f"### {title}", "", f"![{title}]({path.name})", ""]
    body = tables.read_text().split("\n", 1)[1] if "\n" in tables.read_text() else ""
    lines += [body.strip(), "", "## Runs", ""]
    lines += [
        "| run | status | attempts | time of the completed attempts | final evaluation return |",
        "| --- | --- | --- | --- | --- |",
    ]
    for row in sweep_status(spec, state, driver_running=True):
        summary = spec.runs_dir / row.run.name / SUMMARY
        final = (
            json.loads(summary.read_text()).get("eval_return_mean") if summary.is_file() else None
        )
        lines.append(
            f"| {row.run.name} | {row.status} | {row.attempts} | {row.seconds / 60:.1f} min | "
            + ("" if final is None else f"{final:.1f}")
            + " |"
        )
    lines.append("")
    return "\n".join(lines)


def build_report(
    spec: SweepSpec,
    backend: Backend,
    *,
    progress: bool = True,
    argv: Sequence[str] | None = None,
    retry_failed: bool = False,
) -> tuple[Path, SweepResult]:
    """Evaluate the finished runs (through ``backend``) and write the report.

    Returns:
        ``report/README.md`` and what happened to the evaluation jobs.

    Raises:
        ValueError: If no run of the sweep has finished.
        SweepError: If another driver works on the same output directory.
    """
    from terl_wrappers.analysis.predictability import (
        measure_predictability,
        predictability_table,
        write_predictability,
    )
    from terl_wrappers.analysis.tables import write_tables

    runs = finished_runs(spec)
    if not runs:
        raise ValueError(f"no finished runs in {spec.runs_dir}: train them first (terl sweep run)")
    argv = list(argv if argv is not None else sys.argv[1:])
    report = spec.report_dir
    with driver_lock(spec.output_dir):
        state = SweepState.load(spec.state_path, sweep=spec.name)
        state.mark_interrupted()
        plans = [_evaluation_plan(spec, run, state) for run in runs]
        result = run_jobs(
            plans,
            state,
            backend,
            max_attempts=spec.max_attempts,
            retry_failed=retry_failed,
            progress=progress,
            desc="evaluations",
        )
        evaluated = [r for r in runs if state.status("evaluations", r.name) == "done"]
        if not evaluated:
            raise ValueError("no run could be evaluated: see terl sweep status and the logs")
        robustness = merge_csvs(
            [report / "robustness" / f"{r.name}.csv" for r in evaluated],
            report / "robustness.csv",
        )
        parts = [report / "compression" / f"{r.name}.csv" for r in evaluated]
        compression = merge_csvs([p for p in parts if p.is_file()], report / "compression.csv")
        smoothness, smoothness_note = _smoothness(spec, runs)
        tables = write_tables(
            report / "tables.md",
            robustness=robustness,
            runs=[spec.runs_dir / r.name for r in runs],
            compression=compression,
            smoothness=smoothness,
        )
        try:
            bits = measure_predictability([spec.runs_dir / r.name for r in runs])
        except ValueError as err:  # e.g. runs evaluated on a single episode
            bits_section = f"Not measured: {err}."
        else:
            write_predictability(bits, report / "predictability.csv")
            bits_section = (
                "Held-out evaluation episodes under one predictor trained on all runs of the "
                "task (shared) and under each TERL run's own learned predictor (own); mean ± "
                "90% CI over seeds. Fewer bits: more predictable actions.\n\n"
                + predictability_table(bits)
            )
        atomic_write_text(
            tables,
            tables.read_text().rstrip("\n")
            + (f"\n\n{smoothness_note}" if smoothness_note else "")
            + "\n\n## Bits per step of the evaluation actions\n\n"
            + bits_section
            + "\n",
        )
        figures = _figures(spec, runs, robustness, compression, smoothness)
        readme = atomic_write_text(
            report / "README.md", _readme(spec, state, runs, evaluated, figures, tables, argv)
        )
    return readme, result
