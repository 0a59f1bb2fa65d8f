"""Replace this machine's paths in files that go into the repository (the study's archived runs).

A run's training log and its TensorBoard file (the hyperparameters' text) hold the folders it
was run in. Text files (``.log``, ``.json``, ``.txt``, ``.csv``, ``.md``) get a plain
replacement; TensorBoard event files are rewritten record by record with the strings of their
text summaries replaced (a record's checksum covers its bytes, so they cannot be patched in
place); other files (a policy, arrays) are only checked. Then every file is checked, bytes and
all: one that still holds an old path is an error.

    python studies/scrub_paths.py --replace "$PWD=REPO" --replace "$HOME=~" FILE...
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

#: Files replaced in as text; any other file is only checked.
TEXT_SUFFIXES = (".log", ".json", ".txt", ".csv", ".md")


def scrub_events(path: Path, replacements: Sequence[tuple[bytes, bytes]]) -> None:
    """Rewrite a TensorBoard event file with ``old -> new`` applied to its string tensors."""
    # The raw records: the plain loader upgrades old-style scalars into tensors on reading.
    from tensorboard.backend.event_processing.event_file_loader import RawEventFileLoader
    from tensorboard.compat.proto.event_pb2 import Event
    from tensorboard.summary.writer.record_writer import RecordWriter

    events = [Event.FromString(record) for record in RawEventFileLoader(str(path)).Load()]
    for event in events:
        for value in event.summary.value:
            strings = value.tensor.string_val
            for i, text in enumerate(strings):
                for old, new in replacements:
                    text = text.replace(old, new)
                strings[i] = text
    temporary = path.with_name(path.name + ".scrubbed")
    with open(temporary, "wb") as f:
        writer = RecordWriter(f)
        for event in events:
            writer.write(event.SerializeToString())
        writer.flush()
    os.replace(temporary, path)


def scrub(path: Path, replacements: Sequence[tuple[bytes, bytes]]) -> None:
    """Replace the paths in one file (an event file, or text) and check that none is left."""
    if path.name.startswith("events.out.tfevents."):
        scrub_events(path, replacements)
    elif path.suffix in TEXT_SUFFIXES:
        data = path.read_bytes()
        for old, new in replacements:
            data = data.replace(old, new)
        path.write_bytes(data)
    left = [old.decode() for old, _ in replacements if old in path.read_bytes()]
    if left:
        raise ValueError(f"{path} still holds {', '.join(left)}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--replace",
        action="append",
        required=True,
        metavar="OLD=NEW",
        help="a path and its replacement; applied in the order given",
    )
    parser.add_argument("files", nargs="+", type=Path)
    args = parser.parse_args(argv)
    replacements = []
    for pair in args.replace:
        old, sep, new = pair.partition("=")
        if not sep or not old:
            parser.error(f"--replace takes OLD=NEW, got {pair!r}")
        replacements.append((old.encode(), new.encode()))
    try:
        for path in args.files:
            scrub(path, replacements)
    except ModuleNotFoundError as err:
        # The python found first is not the project's (e.g. its virtual environment is off).
        parser.error(
            f"{err.name} is missing from {sys.executable}: run it in the project's environment "
            "(e.g. with its virtual environment activated)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
