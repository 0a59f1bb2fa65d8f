"""``--track``: a run's scalars in Weights & Biases, the same as its TensorBoard logs.

W&B cannot take back what it was sent, while a resumed run drops (from TensorBoard) everything
logged after its checkpoint, and a run killed with SIGKILL loses what W&B had not written yet. So
:class:`Tracking` sends W&B only what a resume keeps, the rows up to the last checkpoint, and a
resumed run first sends again, from the TensorBoard events it keeps, the rows that W&B lacks up
to the checkpoint. W&B then holds each TensorBoard (tag, step) once, with TensorBoard's value.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import secrets
import struct
import warnings
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from terl_wrappers.rl.args import SACArgs
    from terl_wrappers.rl.run_folder import RunFolder


class Tracking:
    """The Weights & Biases run of ``--track``: the run's scalars, one W&B row per step.

    A step's row (its scalars, and ``global_step``) goes to W&B, as W&B step ``step``, once a
    checkpoint at or after it is written (:meth:`checkpointed`), or when the run ends
    (:meth:`finish`): W&B is as up to date as the run's last checkpoint. Values are rounded to
    float32, as TensorBoard stores them. The run's id is kept in ``wandb_id`` in the run folder,
    so that a resumed run goes on in the same W&B run; its arguments are the run's config. W&B's
    files go to ``wandb/`` in the output folder, beside the run folders; ``WANDB_MODE=offline``
    writes the run there only (``wandb sync`` uploads it later).

    On resume, W&B's last step comes from W&B (online: the step it resumes the run at;
    offline: the run's earlier offline folders in ``wandb/``), and the rows after it up to the
    checkpoint come from the TensorBoard events the resumed run keeps.

    Attributes:
        run: The ``wandb`` run.
    """

    def __init__(self, folder: RunFolder, args: SACArgs, start_step: int) -> None:
        import wandb  # the track extra; SACArgs.validate has checked that it is installed

        id_file = folder.path / "wandb_id"
        if not (folder.resume and id_file.is_file()):
            id_file.write_text(secrets.token_hex(8))  # W&B ids: letters and digits
        self.run = wandb.init(
            project=args.wandb_project_name,
            entity=args.wandb_entity,
            name=folder.path.name,
            id=id_file.read_text().strip(),
            resume="allow",
            config=dataclasses.asdict(args),
            dir=str(folder.path.parent),  # wandb/ beside the run folders
        )
        self._pending: dict[int, dict[str, float]] = {}
        self._last = self._last_step_in_wandb()  # W&B holds every row up to this step
        if not folder.resume:
            return
        if self._last > start_step:
            warnings.warn(
                f"--track: W&B already holds steps {start_step + 1} to {self._last} of this run, "
                f"logged by a run that went on past its checkpoint at step {start_step} (a run "
                "that finished, resumed with a longer --total-timesteps): W&B keeps those rows, "
                "TensorBoard the resumed run's",
                stacklevel=2,
            )
        kept = tensorboard_rows(folder.path, upto=start_step)
        self._send({step: row for step, row in kept.items() if step > self._last})

    def add(self, step: int, values: dict[str, float]) -> None:
        """Add scalars to the row of ``step``; W&B gets it at the next checkpoint."""
        row = self._pending.setdefault(step, {})
        row.update({name: float(np.float32(value)) for name, value in values.items()})

    def checkpointed(self, step: int) -> None:
        """Send W&B the rows up to ``step``, that of a checkpoint just written (the TensorBoard
        events of these steps must be on disk already)."""
        self._send({s: self._pending.pop(s) for s in sorted(self._pending) if s <= step})

    def finish(self) -> None:
        """Send W&B the rows left and end the W&B run."""
        self._send(self._pending)
        self._pending = {}
        self.run.finish()

    def _send(self, rows: dict[int, dict[str, float]]) -> None:
        for step in sorted(rows):
            if step > self._last:  # W&B refuses steps below its own
                self.run.log({**rows[step], "global_step": step}, step=step, commit=True)
                self._last = step

    def _last_step_in_wandb(self) -> int:
        """The last step of the run that W&B holds (-1 for none)."""
        if not self.run.offline:
            return self.run.starting_step - 1  # starting_step: after the server's last, or 0
        this = Path(self.run.settings.sync_file).resolve()
        folders = Path(self.run.settings.wandb_dir).glob(f"offline-run-*-{self.run.id}")
        files = [f / f"run-{self.run.id}.wandb" for f in folders]
        steps = [
            row["_step"]
            for file in files
            if file.is_file() and file.resolve() != this
            for row in offline_history(file)
            if "_step" in row
        ]
        return int(max(steps, default=-1))


def tensorboard_rows(path: Path, upto: int) -> dict[int, dict[str, float]]:
    """The scalars TensorBoard shows of the run in ``path``, up to step ``upto``, by step.

    As TensorBoard reads them: all the event files, each resume's purge of the steps after its
    checkpoint applied.
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tensorboard = logging.getLogger("tensorboard")
    level = tensorboard.level
    tensorboard.setLevel(logging.ERROR)  # not its warning of each purge, a "TensorFlow restart"
    try:
        events = EventAccumulator(str(path), size_guidance={"scalars": 0}).Reload()
    finally:
        tensorboard.setLevel(level)
    rows: dict[int, dict[str, float]] = {}
    for tag in events.Tags()["scalars"]:
        for event in events.Scalars(tag):
            if event.step <= upto:
                rows.setdefault(event.step, {})[tag] = event.value
    return rows


def offline_history(file: Path) -> Iterator[dict[str, Any]]:
    """The history rows of a W&B run file (``run-<id>.wandb``), up to where it was cut short.

    Keys with a ``/`` are stored as nested keys; they come back joined by ``/``.
    """
    from wandb.proto import wandb_internal_pb2

    for data in _records(file.read_bytes()):
        record = wandb_internal_pb2.Record()
        try:
            record.ParseFromString(data)
        except Exception:  # protobuf's DecodeError: a record not W&B wrote whole
            return
        if record.WhichOneof("record_type") == "history":
            yield {
                item.key or "/".join(item.nested_key): json.loads(item.value_json)
                for item in record.history.item
            }


_BLOCK = 32 * 1024


def _records(data: bytes) -> Iterator[bytes]:
    """The records of a W&B run file, up to the first chunk that is cut short or damaged.

    The file is a LevelDB log: a 7-byte header (``:W&B``, a magic number, a version), then
    32 KiB blocks of chunks, each with a 7-byte header (CRC-32 of its type and data, length,
    type: 1 whole, 2 first, 3 middle, 4 last); a block's last bytes, too few for a chunk, are
    zeros.
    """
    if data[:4] != b":W&B":
        return
    position, chunks = 7, []
    while position + 7 <= len(data):
        left = _BLOCK - position % _BLOCK
        crc, length, kind = struct.unpack_from("<IHB", data, position)
        if left < 7 or (kind == 0 and length == 0):  # a block's padding
            position += left
            continue
        chunk = data[position + 7 : position + 7 + length]
        if len(chunk) < length or zlib.crc32(chunk, zlib.crc32(bytes([kind]))) != crc:
            return
        position += 7 + length
        if kind in (1, 2):
            chunks = [chunk]
        elif kind in (3, 4) and chunks:
            chunks.append(chunk)
        else:
            return
        if kind in (1, 4):
            yield b"".join(chunks)
            chunks = []
