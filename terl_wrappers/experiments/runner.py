"""The sweep's driver: which runs to start, resume or skip, retries, and the state file.

``run_sweep`` turns every run of a sweep into a job:

* a run whose folder holds ``summary.json`` is finished and skipped;
* a run whose folder holds ``checkpoint.pt`` continues from it (``--resume``);
* any other run starts afresh (a folder left without a checkpoint is emptied first: it holds
  only logs of steps that a restart repeats).

Before any job starts, each script's own parser reads the flags of its runs
(:meth:`~terl_wrappers.experiments.spec.SweepSpec.check_flags`, which imports the scripts; the
dry run, :func:`plan_text`, imports none). A job that fails is started
again (resuming from its last checkpoint) until it has failed ``max_attempts`` times; a usage
error (exit status 2: a flag the script does not know, from a script that could not be checked
before) is not retried, and neither is a run whose resumed attempt failed on a checkpoint that
cannot be read (corrupt, truncated, foreign): every attempt would fail the same way. Such a run
fails at once with that reason, and its folder is kept as it is: the project writes checkpoints
atomically, so an unreadable one was damaged or replaced from outside, and the hours of training
it holds may still be recovered (another torch version, a backup); deleting the run's folder
trains it from scratch. Every attempt, with the last lines of its output, is in the state file
(:mod:`terl_wrappers.experiments.state`); a failed run stays in the grid as ``failed`` until a
later ``run_sweep(..., retry_failed=True)`` gives it new attempts.

:func:`plan_text`, :meth:`SweepResult.summary` and :func:`status_text` are what ``terl sweep
run --dry-run``, ``terl sweep run`` and ``terl sweep status`` print.
"""

from __future__ import annotations

import datetime
import os
import shlex
import shutil
import sys
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from tqdm import tqdm

from terl_wrappers.analysis.runs import method_label, task_name
from terl_wrappers.experiments.backends import FORWARDED_ENV, Job, Outcome, find_scripts_dir
from terl_wrappers.experiments.spec import RunSpec, SweepSpec
from terl_wrappers.experiments.state import STATUSES, SweepState, driver_lock
from terl_wrappers.io import UnreadableFileError, load_torch_file

#: Exit status of a command-line usage error (argparse and tyro); not worth retrying.
USAGE_ERROR = 2
SUMMARY = "summary.json"
CHECKPOINT = "checkpoint.pt"


class Backend(Protocol):
    """What the driver needs of a backend (:class:`LocalBackend`, :class:`RayBackend`)."""

    name: str

    @property
    def capacity(self) -> float: ...

    def submit(self, job: Job) -> Future[Outcome]: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


@dataclass
class JobPlan:
    """A job, and how to prepare it before each attempt and tell whether it is finished.

    Attributes:
        job: The job (the first attempt's command).
        is_done: Before the sweep starts it: whether it is finished already.
        prepare: Before each attempt: the attempt's job and whether it resumes.
        produced: After an attempt that exited with status 0: whether its results are there.
        hopeless: After a failed attempt, given whether it resumed: why no retry can succeed,
            or ``None``.
    """

    job: Job
    is_done: Callable[[], bool]
    prepare: Callable[[], tuple[Job, bool]]
    produced: Callable[[], bool] | None = None
    hopeless: Callable[[bool], str | None] | None = None

    def succeeded(self) -> bool:
        return (self.produced or self.is_done)()


@dataclass(frozen=True)
class SweepResult:
    """Names of the jobs by what happened to them in one :func:`run_jobs`.

    Attributes:
        done: Finished by this call.
        skipped: Finished before it.
        failed: Failed for good (out of attempts, or a usage error), now or before.
    """

    done: list[str]
    skipped: list[str]
    failed: list[str]

    @property
    def ok(self) -> bool:
        """Whether no job failed for good."""
        return not self.failed

    def summary(self, spec: SweepSpec) -> str:
        """What ``terl sweep run`` prints at the end: counts, and the runs that failed."""
        total = len(self.done) + len(self.skipped) + len(self.failed)
        text = (
            f"sweep {spec.name}: {len(self.done)} run(s) trained now, {len(self.skipped)} "
            f"already done, {len(self.failed)} failed, of {total}; runs in {spec.runs_dir}"
        )
        if self.failed:
            source = spec.source if spec.source is not None else "SWEEP_FILE"
            text += f"\nfailed: {', '.join(self.failed)} (terl sweep status {source})"
        return text


def forwarded_env() -> dict[str, str]:
    """The driver's settings that every job needs too (rendering backend, offline Menagerie)."""
    return {name: os.environ[name] for name in FORWARDED_ENV if name in os.environ}


def run_job_plan(spec: SweepSpec, run: RunSpec, scripts_dir: Path) -> JobPlan:
    """The training job of one run (resumes from a checkpoint, cleans a folder without one)."""
    runs_dir = spec.runs_dir.resolve()
    folder = runs_dir / run.name
    script = f"{run.script_name}.py"
    if not (scripts_dir / script).is_file():
        raise FileNotFoundError(
            f"method {run.method!r}: no script {scripts_dir / script} (methods are the file "
            f"names in {scripts_dir}, or [variants] of them)"
        )

    def job(resume: bool) -> Job:
        return Job(
            section="runs",
            name=run.name,
            args=tuple(run.flags(runs_dir, resume=resume, threads=spec.cpus)),
            log=spec.logs_dir.resolve() / f"{run.name}.log",
            script=script,
            scripts_dir=scripts_dir,
            cpus=spec.cpus,
            gpus=spec.gpus,
            env=forwarded_env(),
        )

    def prepare() -> tuple[Job, bool]:
        resume = (folder / CHECKPOINT).is_file()
        if not resume and folder.is_dir():
            shutil.rmtree(folder)
        return job(resume), resume

    def hopeless(resumed: bool) -> str | None:
        if not resumed:
            return None
        try:
            load_torch_file(folder / CHECKPOINT, what="run checkpoint")
        except FileNotFoundError:
            return None  # gone: the next attempt starts afresh
        except UnreadableFileError as err:
            return (
                f"{err}; no attempt can resume from it. Delete {folder} to train the run "
                "from scratch, or put a readable checkpoint back and run with --retry-failed"
            )
        return None

    return JobPlan(job(False), lambda: (folder / SUMMARY).is_file(), prepare, hopeless=hopeless)


#: The first lines of :func:`plan_text`: what a dry run has not checked.
DRY_RUN_NOTE = (
    "# dry run: no script was imported or run, so the scripts' own parsers have not read these\n"
    "# flags (terl sweep run has them read before any run starts, which imports the scripts)"
)


def plan_text(spec: SweepSpec, scripts_dir: str | Path | None = None) -> str:
    """Each run's command and whether it starts, resumes or is skipped (``--dry-run``).

    Runs nothing of the scripts, not even their imports (a sweep file's ``scripts_dir`` may be
    anyone's code): it checks the sweep file and that the scripts exist, not whether their
    parsers accept the flags (:meth:`~terl_wrappers.experiments.spec.SweepSpec.check_flags`,
    which :func:`run_sweep` calls). The text starts with :data:`DRY_RUN_NOTE`, which says so.

    Args:
        spec: The sweep.
        scripts_dir: The training scripts' folder (as in :func:`run_sweep`).

    Raises:
        FileNotFoundError: If the scripts folder, or a method's script, is missing.
    """
    folder = find_scripts_dir(scripts_dir if scripts_dir is not None else spec.scripts_dir)
    plans = [(run, run_job_plan(spec, run, folder)) for run in spec.runs()]
    spec.check_scripts(folder)
    lines = [DRY_RUN_NOTE]
    for run, plan in plans:
        done = plan.is_done()
        resumes = not done and (spec.runs_dir / run.name / CHECKPOINT).is_file()
        note = "done, skipped" if done else ("resumes" if resumes else "starts")
        command = plan.job.command() + ["--resume"] * resumes
        lines += [f"# {run.name}: {note}", shlex.join(command)]
    return "\n".join(lines)


def run_jobs(
    plans: Sequence[JobPlan],
    state: SweepState,
    backend: Backend,
    *,
    max_attempts: int,
    retry_failed: bool = False,
    progress: bool = True,
    desc: str = "runs",
) -> SweepResult:
    """Run the jobs that are not done through ``backend``, recording every attempt in ``state``.

    On ``KeyboardInterrupt`` the running jobs are stopped, recorded as interrupted (they resume
    on the next call) and the interrupt is raised again.
    """
    skipped, done, failed = [], [], []
    todo: deque[JobPlan] = deque()
    for plan in plans:
        section, name = plan.job.section, plan.job.name
        if plan.is_done():
            if state.status(section, name) != "done":
                state.set_status(section, name, "done")
            skipped.append(name)
        elif state.status(section, name) == "failed" and not retry_failed:
            failed.append(name)
        else:
            if state.status(section, name) == "failed":
                state.reset(section, name)
            todo.append(plan)
    in_flight: dict[Future[Outcome], tuple[JobPlan, bool]] = {}
    bar = tqdm(total=len(todo), desc=desc, unit="job", disable=not progress, dynamic_ncols=True)
    try:
        while todo or in_flight:
            while todo and len(in_flight) < backend.capacity:
                plan = todo.popleft()
                job, resumed = plan.prepare()
                state.start(job.section, job.name, job.command(), resumed=resumed)
                in_flight[backend.submit(job)] = plan, resumed
            finished, _ = wait(in_flight, return_when=FIRST_COMPLETED)
            for future in finished:
                plan, resumed = in_flight.pop(future)
                section, name = plan.job.section, plan.job.name
                try:
                    outcome = future.result()
                except Exception as err:  # the backend could not run it (e.g. a lost Ray node)
                    outcome = Outcome(-1, 0.0, f"{type(err).__name__}: {err}")
                if outcome.ok and plan.succeeded():
                    state.finish(section, name, "done", returncode=0)
                    done.append(name)
                    bar.update()
                    continue
                error = outcome.error or ""
                if outcome.ok:
                    error = f"exited with status 0 but is not finished\n{error}".rstrip()
                usage = outcome.returncode == USAGE_ERROR
                reason = plan.hopeless(resumed) if plan.hopeless is not None else None
                if reason is not None:
                    error = f"{error}\n[terl sweep] {reason}".lstrip()
                hopeless = reason is not None
                final = usage or hopeless or state.failures(section, name) + 1 >= max_attempts
                state.finish(
                    section,
                    name,
                    "failed",
                    returncode=outcome.returncode,
                    error=error,
                    final=final,
                )
                last = error.strip().splitlines()[-1] if error.strip() else ""
                verdict = "gave up" if final else "will retry"
                bar.write(
                    f"{name}: failed with status {outcome.returncode} ({verdict}): {last}",
                    file=sys.stderr,
                )
                if final:
                    failed.append(name)
                    bar.update()
                else:
                    todo.append(plan)
    except BaseException:
        backend.stop()
        for plan, _ in in_flight.values():
            state.finish(plan.job.section, plan.job.name, "interrupted", error="sweep stopped")
        raise
    finally:
        bar.close()
    return SweepResult(done=done, skipped=skipped, failed=failed)


def run_sweep(
    spec: SweepSpec,
    backend: Backend,
    *,
    scripts_dir: str | Path | None = None,
    retry_failed: bool = False,
    progress: bool = True,
    argv: Sequence[str] | None = None,
) -> SweepResult:
    """Train every run of the sweep that is not finished.

    Args:
        spec: The sweep.
        backend: Where the runs go.
        scripts_dir: The training scripts' folder (default: the sweep file's ``scripts_dir``,
            else the repository checkout's ``cleanrl_scripts/``).
        retry_failed: Give runs recorded as failed ``max_attempts`` new attempts.
        progress: Show a progress bar.
        argv: The command line (after ``terl``) to record in the state file.

    Raises:
        FileNotFoundError: If the scripts folder, or a method's script, is missing.
        ValueError: If a script refuses the flags of some runs (nothing has started).
        SweepError: If another driver works on the same output directory.
    """
    folder = find_scripts_dir(scripts_dir if scripts_dir is not None else spec.scripts_dir)
    plans = [run_job_plan(spec, run, folder) for run in spec.runs()]
    spec.check_flags(folder)
    with driver_lock(spec.output_dir):
        state = SweepState.load(spec.state_path, sweep=spec.name)
        interrupted = state.mark_interrupted()
        if interrupted and progress:
            print(f"continuing {len(interrupted)} interrupted job(s)", file=sys.stderr)
        state.begin_invocation(list(argv if argv is not None else sys.argv[1:]), backend.name)
        try:
            return run_jobs(
                plans,
                state,
                backend,
                max_attempts=spec.max_attempts,
                retry_failed=retry_failed,
                progress=progress,
            )
        finally:
            state.end_invocation()


@dataclass(frozen=True)
class RunStatus:
    """Where one run of a sweep stands (``terl sweep status``)."""

    run: RunSpec
    status: str
    attempts: int
    failures: int
    error: str | None
    evaluation: str
    """The status of its evaluation for the report (``pending`` while it is not trained)."""
    seconds: float
    """Wall time of its finished attempts."""
    settings_changed: bool
    """Its last attempt ran with other flags than the sweep file gives it now."""

    def record(self) -> dict[str, Any]:
        """The row as ``terl sweep status --json`` prints it (one JSON object per run)."""
        return {
            "run": self.run.name,
            "method": self.run.method,
            "env_id": self.run.env_id,
            "seed": self.run.seed,
            "status": self.status,
            "attempts": self.attempts,
            "failures": self.failures,
            "error": self.error,
            "evaluation": self.evaluation,
            "seconds": self.seconds,
            "settings_changed": self.settings_changed,
        }


def _seconds(attempts: Sequence[dict[str, Any]]) -> float:
    total = 0.0
    for attempt in attempts:
        if attempt.get("started") and attempt.get("finished"):
            start = datetime.datetime.fromisoformat(attempt["started"])
            total += (datetime.datetime.fromisoformat(attempt["finished"]) - start).total_seconds()
    return total


def sweep_status(spec: SweepSpec, state: SweepState, *, driver_running: bool) -> list[RunStatus]:
    """Every run's status: ``done`` when its ``summary.json`` exists, else the state file's.

    A run the state file calls ``running`` while no driver runs was interrupted: ``pending``.
    """
    rows = []
    for run in spec.runs():
        record = state.data["runs"].get(run.name, {"status": "pending", "attempts": []})
        status = record["status"]
        if (spec.runs_dir / run.name / SUMMARY).is_file():
            status = "done"
        elif status == "running" and not driver_running:
            status = "pending"
        errors = [a.get("error") for a in record["attempts"] if a.get("outcome") == "failed"]
        ran = [t for t in record.get("command", [])[2:] if t != "--resume"]
        wanted = run.flags(spec.runs_dir.resolve(), resume=False, threads=spec.cpus)
        rows.append(
            RunStatus(
                run=run,
                status=status,
                attempts=len(record["attempts"]),
                failures=len(errors),
                error=errors[-1] if errors else None,
                evaluation=state.status("evaluations", run.name) if status == "done" else "pending",
                seconds=_seconds(record["attempts"]),
                settings_changed=bool(ran) and ran != wanted,
            )
        )
    return rows


def status_text(spec: SweepSpec, rows: Sequence[RunStatus], *, driver_running: bool) -> str:
    """What ``terl sweep status`` prints: counts, a done/seeds grid, changed flags, failures.

    Args:
        spec: The sweep.
        rows: Its runs' statuses (:func:`sweep_status`).
        driver_running: Whether a driver holds the sweep's output directory now.
    """
    counts = {s: sum(r.status == s for r in rows) for s in STATUSES}
    evaluated = sum(r.evaluation == "done" for r in rows)
    driver = "a driver is running" if driver_running else "no driver running"
    lines = [
        f"sweep {spec.name} ({spec.output_dir}, {driver}): {len(rows)} runs: "
        + ", ".join(f"{n} {s}" for s, n in counts.items())
        + f"; {evaluated} evaluated for the report"
    ]
    width = max(len(task_name(t)) for t in spec.tasks) + 2
    header = "".join(f"{method_label(m):>12}" for m in spec.methods)
    lines += ["", f"{'done/seeds':<{width}}{header}"]
    for env_id in spec.tasks:
        cells = []
        for method in spec.methods:
            of = [r for r in rows if r.run.env_id == env_id and r.run.method == method]
            cells.append(f"{sum(r.status == 'done' for r in of)}/{len(of):<3}".rjust(12))
        lines.append(f"{task_name(env_id):<{width}}{''.join(cells)}")
    for done, note in (
        (True, "are kept as they are (delete a run's folder to train it again)"),
        (False, "continue with the new flags"),
    ):
        changed = [r.run.name for r in rows if r.settings_changed and (r.status == "done") == done]
        if changed:
            lines += [
                "",
                f"{len(changed)} {'finished' if done else 'unfinished'} run(s) last ran with "
                f"other flags than the sweep file gives now and {note}: " + ", ".join(changed),
            ]
    troubled = [r for r in rows if r.failures and r.status != "done"]
    if troubled:
        lines += ["", "failures:"]
    for row in troubled:
        last = (row.error or "").strip().splitlines()
        lines += [
            f"  {row.run.name}: {row.status}, {row.failures} failed attempt(s): "
            f"{last[-1] if last else ''}",
            f"    log: {spec.logs_dir / (row.run.name + '.log')}",
        ]
    return "\n".join(lines)
