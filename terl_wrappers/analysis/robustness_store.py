"""The robustness CSV: one row per episode, read, written and resumed block by block.

One row per evaluated episode (:func:`~terl_wrappers.analysis.robustness.evaluate_robustness`
writes them):

    run,task,method,seed,perturbation,level,episode,return,length

``perturbation`` is :data:`BASELINE` (``none``, ``level`` 0.0) for the unperturbed episodes, or
a name of :data:`~terl_wrappers.analysis.perturbations.PERTURBATIONS`. A *block* is a run's
episodes at one perturbation and level; levels are keyed rounded to 12 decimals, so that a level
read back from the CSV is the level asked for.

Resuming (the rules are :mod:`~terl_wrappers.analysis.robustness`'s): :func:`append_results`
writes a finished block in one synced write; :func:`finished_blocks` reads the CSV back, keeps
what a rerun may keep and says which blocks are done; ``<csv>.settings.json``
(:func:`settings_path`) records the evaluation settings, each perturbation's definition and each
policy file's :func:`policy_fingerprint`; :func:`evaluation_lock` keeps a second evaluation from
writing the same CSV at the same time.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import hashlib
import io
import json
import os
import warnings
from collections import defaultdict
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from terl_wrappers.analysis.runs import run_cells, run_fields
from terl_wrappers.io import atomic_write_text, read_csv_rows, read_versioned_json, write_csv_rows

#: ``perturbation`` and ``level`` of the unperturbed rows.
BASELINE = "none"
BASELINE_LEVEL = 0.0
#: The CSV's columns, in order.
COLUMNS: tuple[str, ...] = (
    "run",
    "task",
    "method",
    "seed",
    "perturbation",
    "level",
    "episode",
    "return",
    "length",
)


@dataclass(frozen=True)
class EpisodeResult:
    """One row of the robustness CSV."""

    run: str
    task: str
    method: str
    seed: int | None
    perturbation: str
    level: float
    episode: int
    episode_return: float
    length: int

    def to_row(self) -> list[str]:
        return [
            *run_cells(self),
            self.perturbation,
            repr(float(self.level)),
            str(self.episode),
            repr(float(self.episode_return)),
            str(self.length),
        ]

    @classmethod
    def from_row(cls, row: Mapping[str, str]) -> EpisodeResult:
        return cls(
            **run_fields(row),
            perturbation=row["perturbation"],
            level=float(row["level"]),
            episode=int(row["episode"]),
            episode_return=float(row["return"]),
            length=int(row["length"]),
        )


def level_key(level: float) -> float:
    """A level as blocks are keyed: rounded to 12 decimals (a level read back from the CSV
    is the level that was asked for)."""
    return round(float(level), 12)


#: A block of the CSV: ``(run, perturbation, level key)``.
BlockKey = tuple[str, str, float]


class EvaluationInUse(RuntimeError):
    """Another process is evaluating into the same CSV."""


def lock_path(csv_path: str | os.PathLike[str]) -> Path:
    """The lock file an evaluation holds while it writes ``csv_path``: ``<csv>.lock``."""
    path = Path(csv_path)
    return path.with_name(path.name + ".lock")


@contextlib.contextmanager
def evaluation_lock(csv_path: str | os.PathLike[str]) -> Iterator[None]:
    """Hold ``<csv>.lock`` for the block: one evaluation writes a CSV at a time.

    Two would both find a block missing and append it twice.

    Raises:
        EvaluationInUse: If another process holds it.
    """
    path = lock_path(csv_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as handle:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise EvaluationInUse(
                f"another evaluation is writing {csv_path} (it holds {path}): let it finish, "
                "or stop it and run again to go on from where it stopped"
            ) from None
        try:
            yield
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


def block_key(r: EpisodeResult) -> BlockKey:
    """The block a row belongs to."""
    return r.run, r.perturbation, level_key(r.level)


def read_results(path: str | os.PathLike[str]) -> list[EpisodeResult]:
    """Read a robustness CSV (as
    :func:`~terl_wrappers.analysis.robustness.evaluate_robustness` writes it).

    A torn last line (an evaluation interrupted, or still writing) is left out with a warning.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If its header is not :data:`COLUMNS`.
    """
    rows, torn = _read(Path(path))
    if torn:
        warnings.warn(f"{path}: incomplete last line left out", stacklevel=2)
    return rows


def _read(path: Path) -> tuple[list[EpisodeResult], bool]:
    """Rows of the CSV and whether it ended in a torn line (which is left out)."""
    if not path.is_file():
        raise FileNotFoundError(f"robustness results not found: {path} is not a file")
    text = path.read_text()
    torn = False
    if text and not text.endswith("\n"):  # an interrupted write: drop the partial last line
        text, torn = text[: text.rfind("\n") + 1], True
    rows = read_csv_rows(path, COLUMNS, "robustness", written_by="terl evaluate", text=text)
    return [EpisodeResult.from_row(row) for row in rows], torn


def write_results(path: str | os.PathLike[str], rows: Sequence[EpisodeResult]) -> Path:
    """Write the rows as a robustness CSV, header first, replacing ``path`` atomically."""
    return write_csv_rows(path, COLUMNS, (r.to_row() for r in rows))


def append_results(path: Path, rows: Sequence[EpisodeResult]) -> None:
    """Append the rows of one block in one write, flushed and synced: an interruption loses at
    most the block being evaluated."""
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(r.to_row() for r in rows)
    with path.open("a") as f:
        f.write(buffer.getvalue())
        f.flush()
        os.fsync(f.fileno())


def settings_path(path: str | os.PathLike[str]) -> Path:
    """The record of a robustness CSV's settings and policies: ``<csv>.settings.json``."""
    path = Path(path)
    return path.with_name(path.name + ".settings.json")


def policy_fingerprint(policy: str | os.PathLike[str]) -> str:
    """SHA-256 of a policy file: a run trained again has another one."""
    digest = hashlib.sha256()
    with Path(policy).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _read_record(path: Path, csv_path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ValueError(
            f"{csv_path} holds results, but not the record of the settings they were evaluated "
            f"with ({path} is missing; an older terl wrote the CSV, or the record was deleted): "
            "write to another CSV, or delete this one to evaluate again"
        )
    return read_versioned_json(path, "robustness settings record")


def _check_settings(csv_path: Path, recorded: Mapping[str, Any], now: Mapping[str, Any]) -> None:
    """Refuse to add episodes evaluated with other settings than the CSV's to it."""
    differ = [
        f"{name} {recorded.get(name)!r} (now {value!r})"
        for name, value in now.items()
        if recorded.get(name) != value
    ]
    if differ:
        raise ValueError(
            f"{csv_path} holds episodes evaluated with other settings: "
            + ", ".join(differ)
            + "; its rows would mix with the new ones. Write to another CSV, or delete it (and "
            f"{settings_path(csv_path).name}) to evaluate again"
        )


def _check_definitions(
    csv_path: Path, recorded: Mapping[str, str], now: Mapping[str, str], rows: Sequence[Any]
) -> None:
    """Refuse to add episodes of a perturbation defined otherwise than the CSV's rows of it."""
    present = {r.perturbation for r in rows}
    differ = [
        f"{name} was {recorded[name]} (now {definition})"
        for name, definition in now.items()
        if name in present and name in recorded and recorded[name] != definition
    ]
    if differ:
        raise ValueError(
            f"{csv_path} holds episodes of perturbations defined otherwise: "
            + "; ".join(differ)
            + ". Write to another CSV, or delete it (and "
            f"{settings_path(csv_path).name}) to evaluate again"
        )


def _without_repeats(path: Path, rows: list[EpisodeResult]) -> tuple[list[EpisodeResult], int]:
    """``rows`` with each episode once, and how many repeats were dropped.

    Raises:
        ValueError: If an episode's repeats differ.
    """
    first: dict[tuple[str, str, float, int], EpisodeResult] = {}
    kept = []
    for r in rows:
        key = (*block_key(r), r.episode)
        if key not in first:
            first[key] = r
            kept.append(r)
        elif first[key] != r:
            raise ValueError(
                f"{path}: episode {r.episode} of {r.run} {r.perturbation} {r.level:g} is written "
                f"twice with different numbers ({first[key]} and {r}); delete one of the two rows"
            )
    repeated = len(rows) - len(kept)
    if repeated:
        warnings.warn(
            f"{path}: {repeated} episode rows were written twice (two evaluations at once?); "
            "keeping each once",
            stacklevel=4,
        )
    return kept, repeated


def finished_blocks(
    path: Path,
    wanted: set[BlockKey],
    episodes: int,
    settings: Mapping[str, Any],
    policies: Mapping[str, str],
    perturbations: Mapping[str, str] | None = None,
) -> set[BlockKey]:
    """The wanted blocks already complete in ``path``, evaluated with ``settings``.

    Rewrites the file without a torn last line, without the rows of wanted blocks that have
    fewer than ``episodes`` episodes, without the rows of runs whose policy file is not the
    one they were evaluated with (``policies``: run -> fingerprint; they are evaluated again),
    and without repeated rows (an episode written twice with the same numbers, as two
    evaluations running at once before :func:`evaluation_lock` wrote them). Other blocks are
    kept as they are. Then records the settings, the definitions of the ``perturbations``
    (name -> definition) and the fingerprints.

    Raises:
        ValueError: If the CSV has rows evaluated with other settings, or no record of them,
            rows of a perturbation whose recorded definition is not the one given, or one
            episode twice with different numbers.
    """
    record_path = settings_path(path)
    rows: list[EpisodeResult] = []
    torn = False
    known: dict[str, str] = {}
    defined: dict[str, str] = {}
    perturbations = dict(perturbations or {})
    if path.exists() and path.stat().st_size > 0:
        rows, torn = _read(path)
    rows, repeated = _without_repeats(path, rows)
    if rows:
        record = _read_record(record_path, path)
        _check_settings(path, record["settings"], settings)
        # Records written before perturbations were recorded hold only the paper's three,
        # whose definitions never changed.
        defined = dict(record.get("perturbations", {}))
        _check_definitions(path, defined, perturbations, rows)
        known = dict(record["policies"])
    changed = sorted(
        {r.run for r in rows if r.run in policies and known.get(r.run) != policies[r.run]}
    )
    if changed:
        warnings.warn(
            f"{path}: the policy file of {', '.join(changed)} changed since its rows were "
            "written; evaluating again",
            stacklevel=3,
        )
    episodes_of: dict[BlockKey, set[int]] = defaultdict(set)
    for r in rows:
        if r.run not in changed:
            episodes_of[block_key(r)].add(r.episode)
    needed = set(range(episodes))
    finished = {key for key in wanted if needed <= episodes_of.get(key, set())}
    stale = {key for key in wanted if key in episodes_of and key not in finished}
    if not rows or torn or stale or changed or repeated:
        write_results(path, [r for r in rows if r.run not in changed and block_key(r) not in stale])
    # After the rows: a crash in between leaves old fingerprints, and the runs evaluated again.
    record = {
        "version": 1,
        "settings": dict(settings),
        "perturbations": {**defined, **perturbations},
        "policies": {**known, **policies},
    }
    atomic_write_text(record_path, json.dumps(record, indent=1, sort_keys=True) + "\n")
    return finished
