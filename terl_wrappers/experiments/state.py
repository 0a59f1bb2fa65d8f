"""A sweep's run state: one JSON file, rewritten atomically after every change.

``sweep_state.json`` in the sweep's output directory records, for every job (a training run, or
a run's evaluation for the report), its status and every attempt::

    {"version": 1, "sweep": "paper",
     "invocations": [{"argv": [...], "backend": "local", "started": "...", "finished": "..."}],
     "runs": {"walker-walk__sac__seed1": {
         "status": "failed", "command": [...],
         "attempts": [{"started": "...", "finished": "...", "outcome": "failed",
                       "returncode": 1, "resumed": false, "error": "...last lines..."}]}},
     "evaluations": {...}}

Statuses: ``pending`` (not started, or interrupted and waiting to continue), ``running``,
``done``, ``failed`` (out of attempts, or a usage error that a retry cannot fix). Attempt
outcomes: ``done``, ``failed`` (counts against ``max_attempts``) and ``interrupted`` (the sweep
was stopped while it ran; does not count).

Only the sweep's driver writes the file, and only one driver works on an output directory at a
time (:func:`driver_lock`).
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from terl_wrappers.io import atomic_write_text, read_versioned_json

STATUSES: tuple[str, ...] = ("pending", "running", "done", "failed")
SECTIONS: tuple[str, ...] = ("runs", "evaluations")
LOCK_FILE = ".sweep.lock"


class SweepError(RuntimeError):
    """A sweep cannot go on as asked (another driver holds its output directory, no Ray)."""


def now() -> str:
    """The current UTC time, ISO 8601 to the second."""
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


@contextlib.contextmanager
def driver_lock(output_dir: str | os.PathLike[str]) -> Iterator[None]:
    """Hold the output directory's lock for the block: one driver per sweep at a time.

    Raises:
        SweepError: If another process holds it (another ``terl sweep run`` or ``report``).
    """
    path = Path(output_dir) / LOCK_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            raise SweepError(
                f"another terl sweep process is working on {path.parent} (it holds {path})"
            ) from err
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def driver_active(output_dir: str | os.PathLike[str]) -> bool:
    """Whether a driver holds the output directory's lock now."""
    path = Path(output_dir) / LOCK_FILE
    if not path.is_file():
        return False
    with path.open("a") as f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        return False


class SweepState:
    """The state file of one sweep (see the module docstring for its layout).

    Example:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "sweep_state.json"
        >>> state = SweepState.load(path, sweep="demo")
        >>> state.start("runs", "cheetah-run__sac__seed1", ["python", "sac.py"], resumed=False)
        >>> state.finish("runs", "cheetah-run__sac__seed1", "failed", returncode=1, error="boom")
        >>> state.failures("runs", "cheetah-run__sac__seed1"), state.status("runs", "x")
        (1, 'pending')
        >>> SweepState.load(path).job("runs", "cheetah-run__sac__seed1")["status"]
        'pending'

    Attributes:
        path: The state file.
        data: Its content (written by :meth:`save`).
    """

    def __init__(self, path: Path, data: dict[str, Any]) -> None:
        self.path = path
        self.data = data

    @classmethod
    def load(cls, path: str | os.PathLike[str], sweep: str | None = None) -> SweepState:
        """Read the state file, or start an empty state if there is none (nothing is written).

        Raises:
            ValueError: If the file is not a sweep state, or belongs to another sweep.
        """
        path = Path(path)
        if path.is_file():
            data = read_versioned_json(path, "sweep state file")
            if sweep is not None and data.get("sweep") != sweep:
                raise ValueError(
                    f"{path} belongs to sweep {data.get('sweep')!r}, not {sweep!r}: give the "
                    "sweep another output_dir"
                )
        else:
            data = {"version": 1, "sweep": sweep, "invocations": []}
        for section in SECTIONS:
            data.setdefault(section, {})
        return cls(path, data)

    def save(self) -> None:
        """Write the state atomically."""
        atomic_write_text(self.path, json.dumps(self.data, indent=1) + "\n")

    def job(self, section: str, name: str) -> dict[str, Any]:
        """The record of one job (created as ``pending`` if new)."""
        if section not in SECTIONS:
            raise ValueError(f"unknown section {section!r}; known: {SECTIONS}")
        return self.data[section].setdefault(name, {"status": "pending", "attempts": []})

    def status(self, section: str, name: str) -> str:
        """A job's status (``pending`` if the state has no record of it)."""
        record = self.data.get(section, {}).get(name)
        return "pending" if record is None else record["status"]

    def failures(self, section: str, name: str) -> int:
        """Failed attempts since the job's last :meth:`reset` (interrupted ones do not count)."""
        record = self.job(section, name)
        attempts = record["attempts"][record.get("retry_from", 0) :]
        return sum(a["outcome"] == "failed" for a in attempts)

    def reset(self, section: str, name: str) -> None:
        """Make a failed job pending with a fresh budget of attempts (its history is kept)."""
        record = self.job(section, name)
        record["retry_from"] = len(record["attempts"])
        record["status"] = "pending"
        self.save()

    def set_status(self, section: str, name: str, status: str) -> None:
        """Set a job's status and save."""
        if status not in STATUSES:
            raise ValueError(f"unknown status {status!r}; known: {STATUSES}")
        self.job(section, name)["status"] = status
        self.save()

    def start(self, section: str, name: str, command: list[str], *, resumed: bool) -> None:
        """Record that an attempt starts."""
        record = self.job(section, name)
        record["status"] = "running"
        record["command"] = command
        record["attempts"].append(
            {"started": now(), "finished": None, "outcome": None, "resumed": resumed}
        )
        self.save()

    def finish(
        self,
        section: str,
        name: str,
        outcome: str,
        *,
        returncode: int | None = None,
        error: str | None = None,
        final: bool = False,
    ) -> None:
        """Record how the last attempt ended.

        ``outcome`` ``done`` makes the job done; ``failed`` and ``interrupted`` make it pending
        again, or ``failed`` with ``final`` (no attempts left, or not worth retrying).
        """
        if outcome not in ("done", "failed", "interrupted"):
            raise ValueError(f"unknown outcome {outcome!r}")
        record = self.job(section, name)
        if not record["attempts"] or record["attempts"][-1]["outcome"] is not None:
            raise ValueError(f"{section}/{name} has no attempt in progress")
        attempt = record["attempts"][-1]
        attempt.update(finished=now(), outcome=outcome, returncode=returncode, error=error)
        if outcome == "done":
            record["status"] = "done"
        else:
            record["status"] = "failed" if final else "pending"
        self.save()

    def mark_interrupted(self) -> list[str]:
        """Close the attempts a killed driver left open (``running`` jobs); returns their names."""
        names = []
        for section in SECTIONS:
            for name, record in self.data[section].items():
                if record["status"] == "running":
                    attempt = record["attempts"][-1]
                    attempt.update(finished=None, outcome="interrupted", error="sweep stopped")
                    record["status"] = "pending"
                    names.append(f"{section}/{name}")
        if names:
            self.save()
        return names

    def begin_invocation(self, argv: list[str], backend: str) -> None:
        """Record that a ``terl sweep`` command starts (its arguments after ``terl``)."""
        self.data["invocations"].append(
            {"argv": argv, "backend": backend, "started": now(), "finished": None}
        )
        self.save()

    def end_invocation(self) -> None:
        """Record that the last ``terl sweep`` command ended."""
        if self.data["invocations"]:
            self.data["invocations"][-1]["finished"] = now()
            self.save()
