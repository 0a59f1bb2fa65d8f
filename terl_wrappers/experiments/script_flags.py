"""Whether a sweep's scripts accept its runs' flags: each script's own parser reads them.

A script whose flags are a class ``Args`` that it reads with ``tyro.cli(Args)`` under
``if __name__ == "__main__":`` (the layout of ``cleanrl_scripts/``) is found by reading its
source (:mod:`ast`), imported (:mod:`importlib`, which runs its top-level code), and tyro parses
each distinct command line of its runs with that class, so that an unknown flag, a value of the
wrong type or a choice the script does not offer is refused before any run starts.
"""

from __future__ import annotations

import ast
import collections.abc
import contextlib
import dataclasses
import importlib.util
import io
import sys
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from terl_wrappers.experiments.backends import readable_error
from terl_wrappers.experiments.flags import flag_name

if TYPE_CHECKING:
    from terl_wrappers.experiments.spec import RunSpec, SweepSpec


def check_run_flags(spec: SweepSpec, scripts_dir: Path) -> None:
    """Have each script of ``spec`` read the command lines of its runs with its own ``Args``.

    See :meth:`~terl_wrappers.experiments.spec.SweepSpec.check_flags`, which checks that the
    scripts exist first.

    Raises:
        ValueError: If a script refuses the flags of some runs (tyro's message, the runs), or
            a script that would check them cannot be imported.
    """
    groups: dict[str, dict[tuple[str, ...], list[RunSpec]]] = {}
    for run in spec.runs():
        flags = tuple(run.arg_tokens(spec.cpus))
        groups.setdefault(run.script_name, {}).setdefault(flags, []).append(run)
    problems = []
    for script, by_flags in groups.items():
        path = scripts_dir / f"{script}.py"
        with _script_args(path) as args_class:
            if args_class is None:
                continue
            single = _single_value_fields(args_class)
            for runs in by_flags.values():
                names = ", ".join(run.name for run in runs[:3])
                more = f" and {len(runs) - 3} more" if len(runs) > 3 else ""
                # Said before tyro parses: its message would name a stray token, not the list.
                lists = [
                    f"  --{name} = {value!r}: the field takes one value; give it one"
                    for name, value in runs[0].args.items()
                    if isinstance(value, list | tuple) and flag_name(name) in single
                ]
                if lists:
                    indented = "\n".join(lists)
                    problems.append(f"{path} refuses the flags of {names}{more}:\n{indented}")
                    continue
                command = runs[0].flags(spec.runs_dir, resume=True, threads=spec.cpus)
                error = _tyro_refusal(args_class, command, prog=path.name)
                if error is None:
                    continue
                *hints, message = error.splitlines()  # tyro's message, then its hints
                indented = "\n".join(f"  {line}" for line in (message, *hints))
                problems.append(f"{path} refuses the flags of {names}{more}:\n{indented}")
    if problems:
        where = spec.source if spec.source is not None else f"sweep {spec.name}"
        raise ValueError(f"{where}: " + "\n".join(problems))


def _reads_args_with_tyro(tree: ast.Module) -> bool:
    """Whether a script defines ``Args`` and calls ``tyro.cli(Args)`` only when run."""
    if not any(isinstance(node, ast.ClassDef) and node.name == "Args" for node in tree.body):
        return False
    return any(
        isinstance(node, ast.If)
        and ast.unparse(node.test) == "__name__ == '__main__'"
        and any(
            isinstance(call, ast.Call) and ast.unparse(call) == "tyro.cli(Args)"
            for call in ast.walk(node)
        )
        for node in tree.body
    )


def _is_sequence(annotation: Any) -> bool:
    """Whether a field of this type takes several values on the command line (tyro)."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _is_sequence(typing.get_args(annotation)[0])
    if origin is typing.Union or origin is types.UnionType:  # e.g. tuple[int, ...] | None
        return any(_is_sequence(arg) for arg in typing.get_args(annotation))
    kind = origin if origin is not None else annotation
    if not isinstance(kind, type) or issubclass(kind, str | bytes):
        return False
    return issubclass(kind, collections.abc.Collection)


def _single_value_fields(args_class: type) -> set[str]:
    """The flags (dashed names) of ``args_class``'s fields that take one value each."""
    if not dataclasses.is_dataclass(args_class):
        return set()
    try:
        hints = typing.get_type_hints(args_class, include_extras=True)
    except Exception:  # an annotation that does not resolve: tyro's own parse will say so
        return set()
    return {
        flag_name(f.name)
        for f in dataclasses.fields(args_class)
        if f.name in hints and not _is_sequence(hints[f.name])
    }


@contextlib.contextmanager
def _script_args(path: Path) -> Iterator[type | None]:
    """The ``Args`` class of a script that reads it with tyro (else ``None``), while in use."""
    tree = ast.parse(path.read_text(), filename=str(path))
    if not _reads_args_with_tyro(tree):
        yield None
        return
    name = f"_terl_sweep_script_{path.stem}"
    loader = importlib.util.spec_from_file_location(name, path)
    if loader is None or loader.loader is None:
        raise ValueError(f"cannot import {path} to check the flags of its runs")
    module = importlib.util.module_from_spec(loader)
    # As when it runs: its folder first on the path. dataclasses and tyro find the module's
    # annotations through sys.modules.
    sys.path.insert(0, str(path.parent))
    sys.modules[name] = module
    try:
        try:
            loader.loader.exec_module(module)
        except Exception as err:
            raise ValueError(
                f"cannot import {path} to check the flags of its runs: {type(err).__name__}: {err}"
            ) from err
        yield module.Args
    finally:
        sys.modules.pop(name, None)
        sys.path.remove(str(path.parent))


class _Utf8Capture(io.StringIO):
    """Captured text that takes UTF-8: tyro then draws the box that :func:`readable_error` reads
    (as in a run's log), whatever the driver's own stdout is."""

    encoding = "utf-8"


def _tyro_refusal(args_class: type, command: list[str], prog: str) -> str | None:
    """tyro's error for ``command`` read as ``args_class``, as plain text; ``None`` if none."""
    import tyro

    captured = _Utf8Capture()
    try:
        # tyro prints its (first) error to stderr, then exits with status 2.
        with contextlib.redirect_stdout(captured), contextlib.redirect_stderr(captured):
            tyro.cli(args_class, args=command, prog=prog)
    except SystemExit as exit_:
        if exit_.code not in (0, None):
            return readable_error(captured.getvalue()).strip() or f"exit status {exit_.code}"
    return None
