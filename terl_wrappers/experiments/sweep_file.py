"""Sweep files: methods x tasks x seeds, the scripts' flags, per-task overrides, evaluation grids.

A sweep file is TOML (read with the standard library's :mod:`tomllib`)::

    name = "paper"
    methods = ["sac_terl", "sac"]            # cleanrl_scripts/<method>.py, or a [variants] name
    tasks = ["dm_control/walker-walk-v0"]    # --env-id of each run
    seeds = 20                               # 1..20, or a list: [1, 2, 3]
    output_dir = "runs/sweeps/paper"         # default: runs/sweeps/<name> (relative to the cwd)
    max_attempts = 3                         # tries per run before it is recorded as failed

    [resources]                              # per run
    cpus = 1                                 # cores (local pinning, Ray num_cpus, torch threads)
    gpus = 0                                 # Ray num_gpus (fractions share a GPU)

    [args]                                   # flags of every run, as in `<script> --help`
    total-timesteps = 1_000_000
    eval-every = 20_000

    [variants.sac_terl_alpha0]               # a method that runs a script with its own flags
    script = "sac_terl"                      # (its runs are <task>__sac_terl_alpha0__seed<n>)
    args = { alpha = 0.0 }

    [[override]]                             # later overrides win; a missing key matches all
    methods = ["sac_terl"]
    tasks = ["dm_control/walker-walk-v0"]
    args = { alpha = 1e-4 }

    [evaluation]                             # terl sweep report: robustness (terl evaluate)
    episodes = 30                            # (grid = "stress": every perturbation, 3 levels)
    [evaluation.perturbations]               # these levels; default: the paper's three grids
    mass = [0.5, 0.75, 1.25, 1.5]

    [compression]                            # terl sweep report: compressibility
    rollout_episodes = 30                    # default: the runs' final evaluation episodes
    exclude_tasks = ["terl/H1Walk-v0"]

``[evaluation]`` takes its levels from a named grid
(:data:`~terl_wrappers.analysis.perturbations.GRIDS`): ``grid = "paper"`` (the default: mass,
action noise and observation noise at the paper's levels) or ``grid = "stress"`` (every
perturbation at an easy, a medium and a hard level); ``perturbations = ["mass", "push"]`` keeps
some of the grid's perturbations. A table ``[evaluation.perturbations]`` of ``name = [levels]``
gives the levels instead (without ``grid``); any perturbation ``terl evaluate`` knows may be
named.

Flag values become command-line tokens: ``true`` -> ``--flag``, ``false`` -> ``--no-flag``,
lists -> several values. A flag's name may be written with dashes or underscores, but only once
per table (``total_timesteps`` and ``total-timesteps`` together are refused). Seeds are >= 0.
The sweep sets ``--env-id``, ``--seed``, ``--output-dir``, ``--run-name``, ``--resume`` and
``--no-progress`` itself (a table that sets one of them, or its ``--no-`` form, is refused), and
``--torch-threads`` (to ``resources.cpus``) unless ``[args]`` sets it.

A value becomes tokens that are only ever values, so that no table can add flags of its own
(``name = ["x", "--output-dir", "/elsewhere"]`` would otherwise move a run out of the sweep's
folder): a flag's name is letters, digits, ``-``, ``_`` and ``.`` (no ``=``), a string value
(or a list's string) may not start with ``-`` (numbers may be negative), and
:meth:`SweepSpec.check_flags` refuses a list for a flag whose field in the script's ``Args``
takes one value.

Whether a script accepts its runs' flags is the script's parser's to say: before a sweep runs,
:meth:`SweepSpec.check_flags` has tyro read every run's command line with the script's own
``Args`` (scripts laid out as ``cleanrl_scripts/`` are), so that an unknown flag, a value of the
wrong type or a choice the script does not offer is refused before any run starts. That imports
the scripts (runs their code); :meth:`SweepSpec.check_scripts` only checks that they exist, and
is what ``terl sweep run --dry-run`` does.
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from terl_wrappers.analysis.perturbations import resolve_perturbations
from terl_wrappers.analysis.robustness import PAPER_EPISODES
from terl_wrappers.analysis.runs import task_name
from terl_wrappers.experiments.flags import RESERVED_FLAGS, flag_name, flag_problem
from terl_wrappers.experiments.spec import (
    CompressionSettings,
    EvaluationSettings,
    Override,
    SweepSpec,
    Variant,
)

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_METHOD = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_TOP_KEYS = {
    "name",
    "methods",
    "tasks",
    "seeds",
    "output_dir",
    "scripts_dir",
    "max_attempts",
    "resources",
    "args",
    "override",
    "variants",
    "evaluation",
    "compression",
}


def _check_keys(table: Mapping[str, Any], allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _strings(value: Any, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ValueError(f"{where} must be a non-empty list of strings, got {value!r}")
    if len(set(value)) != len(value):
        raise ValueError(f"{where} lists an entry twice: {value}")
    return tuple(value)


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            raise ValueError(f"{where} = {value}: a seed count must be positive")
        return tuple(range(1, value + 1))
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise ValueError(f"{where} must be a count or a non-empty list of ints, got {value!r}")
    negative = [v for v in value if v < 0]
    if negative:
        raise ValueError(f"{where} = {value}: seeds must be >= 0, got {negative}")
    if len(set(value)) != len(value):
        raise ValueError(f"{where} lists a seed twice: {value}")
    return tuple(value)


def _reset_seed(table: Mapping[str, Any], where: str) -> int:
    seed = table.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"{where} seed must be an integer >= 0, got {seed!r}")
    return seed


def _positive_int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{where} must be a positive integer, got {value!r}")
    return value


def _optional_positive_int(value: Any, where: str) -> int | None:
    return None if value is None else _positive_int(value, where)


def _flags(table: Any, where: str) -> dict[str, Any]:
    if not isinstance(table, Mapping):
        raise ValueError(f"{where} must be a table of flag = value, got {table!r}")
    flags: dict[str, Any] = {}
    spelled: dict[str, str] = {}
    for key, value in table.items():
        name = flag_name(key)
        if name in spelled:  # e.g. total_timesteps and total-timesteps: which one would win?
            raise ValueError(
                f"{where}: --{name} is given twice, as {spelled[name]!r} and {key!r}; keep one"
            )
        spelled[name] = key
        owner = name.removeprefix("no-")  # --no-resume would undo the sweep's --resume
        if owner in RESERVED_FLAGS:
            what = f"--{name}" if name == owner else f"--{name} (of --{owner})"
            raise ValueError(f"{where}: {what} is set by the sweep for every run; remove it")
        problem = flag_problem(name, value)
        if problem is not None:
            raise ValueError(f"{where}: {problem}")
        flags[name] = value
    return flags


def _override(
    table: Any, index: int, spec_methods: Sequence[str], tasks: Sequence[str]
) -> Override:
    where = f"[[override]] #{index + 1}"
    if not isinstance(table, Mapping):
        raise ValueError(f"{where} must be a table")
    _check_keys(table, {"methods", "tasks", "seeds", "args"}, where)
    if "args" not in table:
        raise ValueError(f"{where} has no args")
    methods = _strings(table["methods"], f"{where}.methods") if "methods" in table else None
    env_ids = _strings(table["tasks"], f"{where}.tasks") if "tasks" in table else None
    seeds = _seeds(table["seeds"], f"{where}.seeds") if "seeds" in table else None
    for kind, names, known in (("method", methods, spec_methods), ("task", env_ids, tasks)):
        missing = sorted(set(names or ()) - set(known))
        if missing:
            raise ValueError(f"{where}: {kind}(s) {missing} are not in the sweep's {kind}s")
    return Override(_flags(table["args"], f"{where}.args"), methods, env_ids, seeds)


def _variants(table: Any, methods: Sequence[str]) -> dict[str, Variant]:
    if not isinstance(table, Mapping):
        raise ValueError("[variants] must be a table of [variants.<name>] tables")
    variants = {}
    for name, entry in table.items():
        where = f"[variants.{name}]"
        if name not in methods:
            raise ValueError(f"{where} is not one of the sweep's methods {list(methods)}")
        if not isinstance(entry, Mapping):
            raise ValueError(f"{where} must be a table with script and args")
        _check_keys(entry, {"script", "args"}, where)
        script = entry.get("script")
        if not isinstance(script, str) or not _METHOD.match(script):
            raise ValueError(f"{where} script must be a script's file name without .py")
        variants[name] = Variant(script, _flags(entry.get("args", {}), f"{where}.args"))
    return variants


def _evaluation(table: Any) -> EvaluationSettings:
    if not isinstance(table, Mapping):
        raise ValueError("[evaluation] must be a table")
    keys = {"episodes", "seed", "max_episode_steps", "perturbations", "grid"}
    _check_keys(table, keys, "[evaluation]")
    perturbations = table.get("perturbations")
    grid = table.get("grid")
    if grid is not None and not isinstance(grid, str):
        raise ValueError(f"[evaluation] grid must be a grid's name (paper, stress), got {grid!r}")
    if isinstance(perturbations, Mapping):
        if grid is not None:
            raise ValueError(
                "[evaluation] gives both grid and a table of levels ([evaluation.perturbations]): "
                "the table's levels are the ones evaluated; drop grid, or give perturbations "
                'as a list of names (perturbations = ["mass", "push"]) to take their levels '
                "from the grid"
            )
    elif perturbations is not None and not (
        isinstance(perturbations, list) and all(isinstance(n, str) for n in perturbations)
    ):
        raise ValueError(
            "[evaluation] perturbations must be a table of name = [levels] "
            "([evaluation.perturbations]) or a list of names"
        )
    return EvaluationSettings(
        perturbations=resolve_perturbations(perturbations, grid or "paper"),
        episodes=_positive_int(table.get("episodes", PAPER_EPISODES), "[evaluation] episodes"),
        seed=_reset_seed(table, "[evaluation]"),
        max_episode_steps=_optional_positive_int(
            table.get("max_episode_steps"), "[evaluation] max_episode_steps"
        ),
    )


def _compression(table: Any) -> CompressionSettings:
    from terl_wrappers.analysis.compression import COMPRESSORS

    if not isinstance(table, Mapping):
        raise ValueError("[compression] must be a table")
    keys = {"algorithm", "decimals", "rollout_episodes", "seed", "max_episode_steps"}
    _check_keys(table, keys | {"exclude_tasks"}, "[compression]")
    algorithm = table.get("algorithm", "bzip2")
    if algorithm not in COMPRESSORS:
        raise ValueError(f"[compression] algorithm {algorithm!r}; known: {sorted(COMPRESSORS)}")
    decimals = table.get("decimals", 1)
    if isinstance(decimals, bool) or not isinstance(decimals, int) or decimals < 0:
        raise ValueError(f"[compression] decimals must be an integer >= 0, got {decimals!r}")
    exclude = table.get("exclude_tasks", [])
    return CompressionSettings(
        algorithm=algorithm,
        decimals=decimals,
        rollout_episodes=_optional_positive_int(
            table.get("rollout_episodes"), "[compression] rollout_episodes"
        ),
        seed=_reset_seed(table, "[compression]"),
        max_episode_steps=_optional_positive_int(
            table.get("max_episode_steps"), "[compression] max_episode_steps"
        ),
        exclude_tasks=_strings(exclude, "[compression] exclude_tasks") if exclude else (),
    )


def parse_sweep(data: Mapping[str, Any], source: Path | None = None) -> SweepSpec:
    """A :class:`SweepSpec` from a sweep file's parsed TOML.

    Example:
        >>> spec = parse_sweep({
        ...     "name": "demo",
        ...     "methods": ["sac", "sac_terl"],
        ...     "tasks": ["dm_control/cheetah-run-v0"],
        ...     "seeds": 2,
        ...     "args": {"total_timesteps": 5000},
        ...     "override": [{"methods": ["sac_terl"], "args": {"alpha": 1e-4}}],
        ... })
        >>> for run in spec.runs():
        ...     print(run.name, run.args)
        cheetah-run__sac__seed1 {'total-timesteps': 5000}
        cheetah-run__sac_terl__seed1 {'total-timesteps': 5000, 'alpha': 0.0001}
        cheetah-run__sac__seed2 {'total-timesteps': 5000}
        cheetah-run__sac_terl__seed2 {'total-timesteps': 5000, 'alpha': 0.0001}

    Raises:
        ValueError: For a missing or unknown key, a bad value, a flag the sweep sets itself,
            a value that would be read as a flag (it starts with ``-``), or two runs with the
            same folder name.
    """
    where = str(source) if source is not None else "sweep"
    _check_keys(data, _TOP_KEYS, where)
    for key in ("name", "methods", "tasks", "seeds"):
        if key not in data:
            raise ValueError(f"{where}: missing {key!r}")
    name = data["name"]
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"{where}: name {name!r} must be letters, digits, '.', '_' or '-'")
    methods = _strings(data["methods"], "methods")
    bad = [m for m in methods if not _METHOD.match(m)]
    if bad:
        raise ValueError(f"methods {bad}: a method is a script's file name without .py")
    tasks = _strings(data["tasks"], "tasks")
    flag_like = [t for t in tasks if t.startswith("-")]
    if flag_like:  # each is --env-id's value: the script would read it as a flag
        raise ValueError(f"tasks {flag_like}: a task id cannot start with '-'")
    short = [task_name(t) for t in tasks]
    clashes = sorted({s for s in short if short.count(s) > 1})
    if clashes:
        raise ValueError(f"tasks {clashes}: two task ids give the same run folder name")
    seeds = _seeds(data["seeds"], "seeds")
    resources = data.get("resources", {})
    if not isinstance(resources, Mapping):
        raise ValueError("[resources] must be a table")
    _check_keys(resources, {"cpus", "gpus"}, "[resources]")
    cpus = _positive_int(resources.get("cpus", 1), "[resources] cpus")
    gpus = resources.get("gpus", 0)
    if isinstance(gpus, bool) or not isinstance(gpus, int | float) or not 0 <= gpus < math.inf:
        raise ValueError(f"[resources] gpus must be a number >= 0, got {gpus!r}")
    overrides = data.get("override", [])
    if not isinstance(overrides, list):
        raise ValueError("override must be an array of tables: [[override]]")
    output_dir = data.get("output_dir", f"runs/sweeps/{name}")
    scripts_dir = data.get("scripts_dir")
    for key, value in (("output_dir", output_dir), ("scripts_dir", scripts_dir)):
        if value is not None and (not isinstance(value, str) or not value):
            raise ValueError(f"{where}: {key} must be a non-empty path string, got {value!r}")
    return SweepSpec(
        name=name,
        methods=methods,
        tasks=tasks,
        seeds=seeds,
        args=_flags(data.get("args", {}), "[args]"),
        overrides=tuple(_override(o, i, methods, tasks) for i, o in enumerate(overrides)),
        variants=_variants(data.get("variants", {}), methods),
        output_dir=Path(output_dir),
        scripts_dir=None if scripts_dir is None else Path(scripts_dir),
        cpus=cpus,
        gpus=float(gpus),
        max_attempts=_positive_int(data.get("max_attempts", 3), "max_attempts"),
        evaluation=_evaluation(data.get("evaluation", {})),
        compression=_compression(data.get("compression", {})),
        source=source,
    )


def load_sweep(path: str | os.PathLike[str]) -> SweepSpec:
    """Read a sweep file (TOML).

    ``output_dir`` and ``scripts_dir`` in the file are relative to the current directory.

    Raises:
        FileNotFoundError: If there is no such file.
        ValueError: If it is not valid TOML or not a valid sweep.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"sweep file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{path} is not valid TOML: {err}") from err
    return parse_sweep(data, source=path)
