"""A run's command-line flags: their names, the tokens of a value, the flags a sweep sets itself.

A flag's name is written as in a script's ``--help`` (letters, digits, ``-``, ``_`` and ``.``;
dashes and underscores alike, :func:`flag_name`); a value becomes tokens that are only ever
values (:func:`flag_tokens`), so that no sweep file can add flags of its own.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

#: Flags the sweep sets for every run (:meth:`~terl_wrappers.experiments.spec.RunSpec.flags`); a
#: sweep file may not set them, nor their ``no-`` forms.
RESERVED_FLAGS: frozenset[str] = frozenset(
    {"env-id", "seed", "output-dir", "run-name", "resume", "progress"}
)

# A flag's name as tyro spells its fields (dots: nested dataclasses); no "=", no spaces.
_FLAG = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def flag_name(key: str) -> str:
    """A flag's canonical name: dashes, no leading ``--``.

    Example:
        >>> flag_name("total_timesteps"), flag_name("--eval-every")
        ('total-timesteps', 'eval-every')
    """
    return key.removeprefix("--").replace("_", "-")


def flag_problem(name: str, value: Any) -> str | None:
    """Why ``--name value`` would not be one flag and its values only, or ``None``.

    A name with ``=`` or a value that starts with ``-`` would be read as a flag of its own:
    one that comes after the sweep's ``--output-dir`` and ``--run-name``, so wins over them.
    """
    if not _FLAG.match(name):
        return (
            f"{name!r} is not a flag's name: write it as in the script's --help, with letters, "
            "digits, '-', '_' or '.'"
        )
    if isinstance(value, Mapping):
        return f"--{name} = {value!r}: a flag's value cannot be a table"
    values = value if isinstance(value, list | tuple) else [value]
    for item in values:
        if isinstance(item, Mapping | list | tuple):
            return f"--{name} = {value!r}: a list's items must be strings, numbers or booleans"
        if isinstance(item, float) and not math.isfinite(item):
            return f"--{name} = {value}: values must be finite"
        if isinstance(item, str) and item.startswith("-"):
            return (
                f"--{name} = {value!r}: the value {item!r} starts with '-', so the script "
                "would read it as a flag; give each flag its own key in the table"
            )
    return None


def flag_tokens(name: str, value: Any) -> list[str]:
    """Command-line tokens of one flag, as tyro reads them.

    tyro parses command lines but does not write them: these rules are the inverse of its
    parsing for the values a TOML file holds.
    :meth:`~terl_wrappers.experiments.spec.SweepSpec.check_flags` has tyro read the tokens back
    with each script's ``Args``, so that what a script would not read is refused before any run
    starts.

    Example:
        >>> flag_tokens("alpha", 1e-05), flag_tokens("resume", True)
        (['--alpha', '1e-05'], ['--resume'])
        >>> flag_tokens("progress", False), flag_tokens("dims", [0, 1])
        (['--no-progress'], ['--dims', '0', '1'])

    Raises:
        ValueError: If the tokens would hold more than this flag (a value that starts with
            ``-``, a name with ``=``), or the value is a table.
    """
    problem = flag_problem(name, value)
    if problem is not None:
        raise ValueError(problem)
    if isinstance(value, bool):
        return [f"--{name}" if value else f"--no-{name}"]
    if isinstance(value, list | tuple):
        return [f"--{name}", *(str(v) for v in value)]
    return [f"--{name}", str(value)]
