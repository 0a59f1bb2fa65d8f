"""Where a sweep's jobs run: a local process pool, or a Ray cluster.

A :class:`Job` is one subprocess: a training script (``cleanrl_scripts/<method>.py``) or a Python
module (a run's evaluation), its arguments, and the log file its output is appended to. Both
backends run it through :func:`execute_job` and return a :class:`concurrent.futures.Future` of
its :class:`Outcome`; the driver (:mod:`terl_wrappers.experiments.runner`) decides what the
outcome means.

* :class:`LocalBackend`: ``jobs`` subprocesses at a time, each pinned to its own
  ``cpus`` cores (``sched_setaffinity``) with as many torch/OpenMP threads.
* :class:`RayBackend`: one Ray task per job, declaring ``num_cpus`` and ``num_gpus``; the same
  code runs on a laptop's local Ray (``ray.init()``) and on a cluster (``address``). The
  output directory must be on storage that every node sees at the same path (a shared
  filesystem, or the one machine of a single-node cluster); each node needs this package
  installed and the scripts, at the driver's path or found by :func:`find_scripts_dir`.

On Linux a job's subprocess is killed when the process that started it dies (a killed driver,
or a Ray worker torn down with its driver), so no orphan keeps writing into a run that a
restarted sweep resumes.
"""

from __future__ import annotations

import ctypes
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: Lines of a failed job's log kept as its error in the state file.
ERROR_LINES = 25
#: Bytes at the end of a failed job's output read for its error (a traceback or usage box).
_ERROR_BYTES = 64 * 1024
#: Environment variables passed on to every job when the driver has them set.
FORWARDED_ENV: tuple[str, ...] = ("MUJOCO_GL", "MENAGERIE_ROOT")
_PR_SET_PDEATHSIG = 1
#: Environment variable of the niceness of the workers of a Ray started on this machine.
RAY_NICENESS = "RAY_worker_niceness"


def default_scripts_dir() -> Path | None:
    """``cleanrl_scripts/`` of the checkout this package runs from, if it is one.

    The scripts are a folder of the repository, not part of the installed package: an editable
    install (or running from a checkout) has them beside the package.
    """
    candidate = Path(__file__).resolve().parents[2] / "cleanrl_scripts"
    return candidate if candidate.is_dir() else None


def find_scripts_dir(explicit: str | os.PathLike[str] | None = None) -> Path:
    """The folder with the training scripts: ``explicit``, else the checkout's, else ``./``'s.

    Raises:
        FileNotFoundError: If ``explicit`` is not a folder, or no ``cleanrl_scripts/`` is found.
    """
    if explicit is not None:
        path = Path(explicit)
        if not path.is_dir():
            raise FileNotFoundError(f"scripts folder not found: {path}")
        return path.resolve()
    checkout = default_scripts_dir()
    if checkout is not None:
        return checkout
    local = Path.cwd() / "cleanrl_scripts"
    if local.is_dir():
        return local.resolve()
    raise FileNotFoundError(
        "cannot find cleanrl_scripts/: this install of terl-wrappers is not a checkout of the "
        "repository. Clone it and pass --scripts-dir PATH/cleanrl_scripts (or set scripts_dir "
        "in the sweep file)"
    )


@dataclass(frozen=True)
class Job:
    """One subprocess of a sweep.

    Attributes:
        section: ``"runs"`` (training) or ``"evaluations"`` (the report's).
        name: Unique within its section (a run's folder name).
        args: Arguments after the program.
        log: File the job's stdout and stderr are appended to.
        script: A script's file name (``"sac.py"``), looked up in ``scripts_dir``; or
        module: a module run with ``python -m``.
        scripts_dir: Where the driver found the scripts.
        cpus: Cores (local pinning, Ray ``num_cpus``, torch and OpenMP threads).
        gpus: Ray ``num_gpus``.
        env: Extra environment variables.
    """

    section: str
    name: str
    args: tuple[str, ...]
    log: Path
    script: str | None = None
    module: str | None = None
    scripts_dir: Path | None = None
    cpus: int = 1
    gpus: float = 0.0
    env: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if (self.script is None) == (self.module is None):
            raise ValueError("a job runs either a script or a module")

    def command(self, scripts_dir: Path | None = None) -> list[str]:
        """The full command on this machine (``scripts_dir`` replaces the driver's folder)."""
        if self.module is not None:
            return [sys.executable, "-m", self.module, *self.args]
        folder = scripts_dir or self.scripts_dir
        if folder is None:
            raise FileNotFoundError(f"no scripts folder for {self.script}")
        return [sys.executable, str(folder / str(self.script)), *self.args]


@dataclass(frozen=True)
class Outcome:
    """How a job's subprocess ended.

    Attributes:
        returncode: Its exit status (negative: killed by that signal; 127: no script found).
        seconds: Wall time.
        error: The last lines of its output if it failed, else ``None``.
        host: The machine it ran on.
    """

    returncode: int
    seconds: float
    error: str | None = None
    host: str = ""

    @property
    def ok(self) -> bool:
        """Whether it exited with status 0."""
        return self.returncode == 0


def _unbox(top: str, inside: list[str]) -> list[str]:
    """A box's lines as plain ones: its other sections first, then ``title: message``."""
    title = top.strip("╭╮─ ")
    sections: list[list[str]] = [[]]
    for line in inside:
        content = line.strip().strip("│").strip()
        if content and set(content) <= {"─"}:  # a rule between sections
            sections.append([])
        elif content:
            sections[-1].append(content)
    texts = [" ".join(section) for section in sections if section]
    if not texts:
        return [title] if title else []
    message = texts[0]
    if title and not message.startswith(title):
        message = f"{title}: {message}"
    return [*texts[1:], message]


def readable_error(text: str) -> str:
    r"""A job's output with every box drawn around a message (tyro's usage errors) as plain text.

    Each box becomes its sections (help, hints) as one line each, then its title and message,
    last, where ``terl sweep status`` and the driver look; wrapped lines are joined.

    Example:
        >>> print(readable_error(
        ...     "starting\n"
        ...     "╭─ Unrecognized options ───────────────╮\n"
        ...     "│ Unrecognized options: --bogus-flag,  │\n"
        ...     "│ 3                                    │\n"
        ...     "│ ──────────────────────────────────── │\n"
        ...     "│ For full helptext, run sac.py --help │\n"
        ...     "╰──────────────────────────────────────╯"
        ... ))
        starting
        For full helptext, run sac.py --help
        Unrecognized options: --bogus-flag, 3
    """
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        if lines[i].lstrip().startswith("╭"):
            end = next((j for j in range(i + 1, len(lines)) if lines[j].lstrip()[:1] != "│"), None)
            if end is not None and lines[end].lstrip().startswith("╰"):
                out += _unbox(lines[i].strip(), lines[i + 1 : end])
                i = end + 1
                continue
        out.append(lines[i])
        i += 1
    return "\n".join(out)


def _tail(path: Path, start: int, lines: int = ERROR_LINES) -> str:
    """The last lines a job wrote to its log since ``start``, readable (see above)."""
    with path.open("rb") as f:
        f.seek(max(start, f.seek(0, os.SEEK_END) - _ERROR_BYTES))
        text = f.read().decode(errors="replace")
    return "\n".join(readable_error(text).rstrip().splitlines()[-lines:])


def _child_setup(cores: Sequence[int] | None) -> None:
    """In the child, before exec: pin to ``cores``; die with the parent (Linux)."""
    if cores is not None:
        os.sched_setaffinity(0, cores)
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def _job_env(job: Job) -> dict[str, str]:
    env = dict(os.environ)
    threads = str(job.cpus)
    env.update(OMP_NUM_THREADS=threads, MKL_NUM_THREADS=threads, PYTHONUNBUFFERED="1")
    env.update(job.env)
    return env


def resolve_job_scripts(job: Job) -> Path | None:
    """The scripts folder on this machine: the driver's if it exists here, else this one's."""
    if job.script is None:
        return None
    if job.scripts_dir is not None and (job.scripts_dir / job.script).is_file():
        return job.scripts_dir
    local = default_scripts_dir()
    if local is not None and (local / job.script).is_file():
        return local
    raise FileNotFoundError(
        f"{job.script} not found on this machine (looked in {job.scripts_dir} and in the "
        "checkout of the installed package)"
    )


def execute_job(
    job: Job,
    cores: Sequence[int] | None = None,
    processes: set[subprocess.Popen[bytes]] | None = None,
) -> Outcome:
    """Run ``job``'s subprocess to its end, appending its output to ``job.log``.

    Args:
        job: The job.
        cores: CPU cores to pin it to (``None``: no pinning).
        processes: A set that holds the running subprocess while it runs (so that a backend
            can stop it).

    Returns:
        Its return code, run time and, if it failed, the last lines of its output.
    """
    start_time = time.monotonic()
    host = os.uname().nodename
    job.log.parent.mkdir(parents=True, exist_ok=True)
    with job.log.open("ab") as log:
        start = log.tell()
        try:
            command = job.command(resolve_job_scripts(job))
        except FileNotFoundError as err:
            log.write(f"[terl sweep] {err}\n".encode())
            return Outcome(127, time.monotonic() - start_time, str(err), host)
        header = f"[terl sweep] {time.strftime('%Y-%m-%d %H:%M:%S')} on {host}: "
        log.write((header + " ".join(command) + "\n").encode())
        log.flush()
        process = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
            env=_job_env(job),
            preexec_fn=lambda: _child_setup(cores),
        )
        if processes is not None:
            processes.add(process)
        try:
            returncode = process.wait()
        finally:
            if processes is not None:
                processes.discard(process)
    error = None if returncode == 0 else _tail(job.log, start)
    return Outcome(returncode, time.monotonic() - start_time, error, host)


def available_cores() -> list[int]:
    """The CPU cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


class LocalBackend:
    """A pool of subprocesses on this machine, each pinned to its share of the cores.

    Args:
        jobs: Jobs at a time (default: the cores this process may use // ``cpus``, at least 1).
        cpus: Cores per job. When ``jobs * cpus`` fits in the available cores, job slot ``i``
            is pinned to cores ``i*cpus .. (i+1)*cpus - 1``; otherwise jobs are not pinned.

    Attributes:
        name: ``"local"``, as the state file records it.
        jobs: Jobs at a time.
        cpus: Cores per job.
    """

    name = "local"

    def __init__(self, jobs: int | None = None, cpus: int = 1) -> None:
        if cpus < 1:
            raise ValueError(f"cpus per job must be positive, got {cpus}")
        if jobs is not None and jobs < 1:
            raise ValueError(f"jobs must be positive, got {jobs}")
        cores = available_cores()
        self.cpus = cpus
        self.jobs = jobs or max(1, len(cores) // cpus)
        fits = self.jobs * cpus <= len(cores)
        self._slots: queue.Queue[tuple[int, ...] | None] = queue.Queue()
        for i in range(self.jobs):
            self._slots.put(tuple(cores[i * cpus : (i + 1) * cpus]) if fits else None)
        self._pool = ThreadPoolExecutor(self.jobs, thread_name_prefix="terl-sweep")
        self._processes: set[subprocess.Popen[bytes]] = set()

    @property
    def capacity(self) -> int:
        """Jobs worth submitting at once (more would only wait in the pool's queue)."""
        return self.jobs

    def _run(self, job: Job) -> Outcome:
        cores = self._slots.get()
        try:
            return execute_job(job, cores, self._processes)
        finally:
            self._slots.put(cores)

    def submit(self, job: Job) -> Future[Outcome]:
        """Run ``job`` as soon as a slot is free; the future gives its outcome."""
        return self._pool.submit(self._run, job)

    def stop(self) -> None:
        """Terminate the running subprocesses (the driver is stopping)."""
        for process in list(self._processes):
            process.terminate()

    def close(self) -> None:
        """Wait for the running jobs, drop the queued ones, end the pool's threads."""
        self._pool.shutdown(wait=True, cancel_futures=True)


def _ray_execute(job: Job) -> Outcome:
    return execute_job(job)


class RayBackend:
    """One Ray task per job, on a local Ray or a cluster.

    Args:
        address: A cluster to connect to (``"auto"``, ``"HOST:6379"``, ``"ray://HOST:10001"``);
            ``None`` uses the Ray this process already started (``ray.init(...)``), or starts a
            local one whose workers run at this process's niceness (Ray's default is 15;
            ``RAY_worker_niceness`` in the environment chooses another).
        num_cpus: CPUs of a local Ray this backend starts (default: all).
        ray_init: More keyword arguments of ``ray.init``.

    Attributes:
        name: ``"ray"``, as the state file records it.

    Raises:
        ImportError: If Ray is not installed.
    """

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        num_cpus: int | None = None,
        ray_init: dict[str, Any] | None = None,
    ) -> None:
        try:
            import ray
        except ImportError as err:
            raise ImportError(
                "the Ray backend needs Ray: pip install 'terl-wrappers[ray]'"
            ) from err
        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if address is None:
                kwargs["num_cpus"] = num_cpus
                # Ray starts its workers at niceness 15, which starves the runs on a busy
                # machine; give them the driver's priority, as the local backend does.
                os.environ.setdefault(RAY_NICENESS, str(os.nice(0)))
            kwargs.update(ray_init or {})
            ray.init(address=address, **kwargs)
            self._started = True
        self._remote = ray.remote(_ray_execute)
        self._refs: list[Any] = []
        self._lock = threading.Lock()

    @property
    def capacity(self) -> float:
        """Every job is submitted at once; Ray queues what the cluster cannot run yet."""
        return float("inf")

    def submit(self, job: Job) -> Future[Outcome]:
        """Send ``job`` to Ray as a task with its resources; the future gives its outcome."""
        ref = self._remote.options(
            num_cpus=job.cpus, num_gpus=job.gpus, max_retries=0, name=f"terl:{job.name}"
        ).remote(job)
        with self._lock:
            self._refs.append(ref)
        return ref.future()

    def stop(self) -> None:
        """Cancel the submitted tasks (their subprocesses die with their workers)."""
        with self._lock:
            refs, self._refs = self._refs, []
        for ref in refs:
            self._ray.cancel(ref, force=True)

    def close(self) -> None:
        """Shut Ray down if this backend started it (a Ray started by the caller is left)."""
        if self._started:
            self._ray.shutdown()
