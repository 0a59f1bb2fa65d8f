"""Crash-safe file writing and clear file reading, shared by checkpoints, run outputs, result
CSVs and sweep state."""

from __future__ import annotations

import csv
import io
import json
import os
import re
import tempfile
import threading
import warnings
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import torch

#: The first bytes of a torch file (a zip archive, ``torch.save``'s format since torch 1.6).
_ZIP_MAGIC = b"PK\x03\x04"
#: The first byte of a pickle (protocol 2 or later; torch's format before 1.6).
_PICKLE_START = b"\x80"
_UMASK_LOCK = threading.Lock()


class UnreadableFileError(ValueError):
    """A file that exists but cannot be read: empty, truncated, corrupt or of another kind.

    The message names the file and says what is wrong with it (:func:`unreadable` words it).

    Attributes:
        path: The file, where known.
    """

    def __init__(self, message: str, path: str | os.PathLike[str] | None = None) -> None:
        super().__init__(message)
        self.path = None if path is None else Path(path)


def unreadable(path: str | os.PathLike[str], what: str, reason: str) -> UnreadableFileError:
    """The error for ``path``, a ``what`` (its role) that cannot be read because of ``reason``.

    Example:
        >>> str(unreadable("runs/a/model.pt", "policy file", "it is empty (0 bytes)"))
        'policy file runs/a/model.pt cannot be read: it is empty (0 bytes)'
    """
    return UnreadableFileError(f"{what} {path} cannot be read: {reason}", path)


def write_csv_rows(
    path: str | os.PathLike[str], columns: Sequence[str], rows: Iterable[Sequence[str]]
) -> Path:
    """Write a results CSV, header first, one line per row (``\\n``), replacing ``path``
    atomically; returns its path."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    writer.writerows(rows)
    return atomic_write_text(path, buffer.getvalue())


def read_csv_rows(
    path: str | os.PathLike[str],
    columns: Sequence[str],
    kind: str,
    *,
    written_by: str,
    text: str | None = None,
) -> list[dict[str, str]]:
    """The rows of a results CSV whose header is ``columns``, each a dict of its cells.

    Args:
        path: The CSV.
        columns: Its header, in order.
        kind: What it holds, as the messages name it (``"compression"``).
        written_by: The command that writes it, as the messages name it (``"terl compress"``).
        text: The file's text, where the caller has read it already.

    Raises:
        FileNotFoundError: If there is no such file.
        ValueError: If its header is not ``columns`` (another CSV, e.g. another kind's).
    """
    path = Path(path)
    if text is None:
        if not path.is_file():
            raise FileNotFoundError(f"{kind} results not found: {path} is not a file")
        with path.open(newline="") as f:
            text = f.read()
    reader = csv.DictReader(io.StringIO(text))
    if tuple(reader.fieldnames or ()) != tuple(columns):
        raise ValueError(
            f"{path} is not a {kind} CSV: its columns are {reader.fieldnames}, expected "
            f"{list(columns)}; pass the CSV that {written_by} wrote"
        )
    return list(reader)


def _umask() -> int:
    """The process's umask, read without changing it where Linux allows."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    # Elsewhere os.umask must set a value to read one; a restrictive one, should another thread
    # create a file meanwhile.
    with _UMASK_LOCK:
        mask = os.umask(0o077)
        os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike[str], write: Callable[[BinaryIO], object]) -> Path:
    """Let ``write`` fill a binary file that replaces ``path`` only once it is complete.

    The data goes to a temporary file in the same folder, is flushed to disk, and then replaces
    ``path`` in one rename; a crash leaves either the old file or the new one, never a partial
    one. The file gets the permissions of any new file (``0o666`` less the umask, e.g.
    ``-rw-r--r--``), not the temporary file's private ``-rw-------``.

    Returns:
        The path written, as a :class:`~pathlib.Path`.

    Example:
        >>> import stat, tempfile
        >>> path = atomic_write(Path(tempfile.mkdtemp()) / "a.bin", lambda f: f.write(b"abc"))
        >>> path.read_bytes(), stat.S_IMODE(path.stat().st_mode) == 0o666 & ~_umask()
        (b'abc', True)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return path


def atomic_torch_save(obj: Any, path: str | os.PathLike[str]) -> Path:
    """Write ``torch.save(obj)`` to ``path`` atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda f: torch.save(obj, f))


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_write`)."""
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def read_versioned_json(path: str | os.PathLike[str], what: str, version: int = 1) -> dict:
    """The JSON object in ``path`` whose ``"version"`` is ``version`` (the records terl keeps
    beside its results: a sweep's state, a robustness CSV's settings).

    Raises:
        ValueError: If the file is not JSON, not an object, or of another version; the message
            calls it "a ``what``".

    Example:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "state.json"
        >>> _ = path.write_text('{"version": 2}')
        >>> read_versioned_json(path, "sweep state file")
        Traceback (most recent call last):
        ...
        ValueError: ... is not a sweep state file (version 1)
    """
    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not a {what}: {err}") from err
    if not isinstance(data, dict) or data.get("version") != version:
        raise ValueError(f"{path} is not a {what} (version {version})")
    return data


def _torch_detail(err: Exception) -> str:
    """torch's own words on what it could not read, without its advice to load unsafely."""
    text = str(err)
    match = re.search(r"WeightsUnpickler error: (.+)", text)
    line = match[1] if match else (text.strip().splitlines() or [""])[0]
    line = line.split(". This is an internal miniz error")[0]
    line = re.sub(r"\[enforce fail at [^\]]*\]\s*\.?", "", line).strip()
    if "weights_only" in line:
        line = ""
    return f"{type(err).__name__}: {line}" if line else type(err).__name__


def _unreadable_reason(path: Path, size: int, err: Exception) -> str:
    """What is wrong with a file that ``torch.load`` failed on, in a few words."""
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    with path.open("rb") as f:
        head = f.read(len(_ZIP_MAGIC))
    detail = _torch_detail(err)
    unsupported = re.search(r"Unsupported global: GLOBAL ([\w.]+)", str(err))
    if unsupported:
        return (
            f"it holds Python objects other than tensors and plain values ({unsupported[1]}): "
            "terl-wrappers did not write it"
        )
    if head == _ZIP_MAGIC:
        if "central directory" in str(err):
            return f"it is truncated or corrupt: its {size} bytes end before its archive's index"
        return f"it is a damaged torch file or a zip archive of another kind ({detail})"
    if head.startswith(_PICKLE_START):
        if isinstance(err, EOFError) or "truncated" in str(err):
            return f"it is truncated: its {size} bytes end in the middle of its data"
        return f"it is a Python pickle, not a torch file of terl-wrappers ({detail})"
    return f"it is not a torch file: it starts with {head!r}, not a zip archive's header"


def load_torch_file(path: str | os.PathLike[str], *, what: str) -> Any:
    """``torch.load`` of tensors and plain values onto the CPU, with one clear error per problem.

    Args:
        path: The file.
        what: The file's role, for the messages (``"run checkpoint"``, ``"policy file"``).

    Raises:
        FileNotFoundError: If the file does not exist.
        UnreadableFileError: If it is empty, truncated or corrupt, not a torch file, or holds
            Python objects other than tensors and plain values (a file this project did not
            write); the message names the file and what is wrong with it.

    Example:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "model.pt"
        >>> _ = path.write_bytes(b"")
        >>> load_torch_file(path, what="policy file")
        Traceback (most recent call last):
        ...
        terl_wrappers.io.UnreadableFileError: policy file ... cannot be read: it is empty (0 bytes)
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path} does not exist or is not a file")
    size = path.stat().st_size
    if size == 0:
        raise unreadable(path, what, "it is empty (0 bytes)")
    try:
        with warnings.catch_warnings():
            # Said of every pickle that torch.save did not write; the error below says more.
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            return torch.load(path, map_location="cpu", weights_only=True)
    except MemoryError:
        raise
    except Exception as err:  # torch raises many kinds for bad bytes; each means the same here
        raise unreadable(path, what, _unreadable_reason(path, size, err)) from None


def check_format_version(
    path: str | os.PathLike[str], version: object, what: str, supported: int
) -> None:
    """Refuse a file whose format version is not the one this code reads.

    Args:
        path: The file, for the message.
        version: The version the file records.
        what: The file's role, for the message (``"policy file"``, ``"run checkpoint"``).
        supported: The version this code reads.

    Raises:
        ValueError: If ``version`` is not ``supported``.

    Example:
        >>> check_format_version("runs/a/model.pt", 2, "policy file", 1)
        Traceback (most recent call last):
        ...
        ValueError: runs/a/model.pt is a policy file of format version 2; this ... reads version 1
    """
    if version != supported:
        raise ValueError(
            f"{path} is a {what} of format version {version!r}; this terl-wrappers reads "
            f"version {supported}"
        )
