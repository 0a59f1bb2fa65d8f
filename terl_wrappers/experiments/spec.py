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

import ast
import collections.abc
import contextlib
import dataclasses
import importlib.util
import io
import math
import os
import re
import sys
import tomllib
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from terl_wrappers.analysis.robustness import PAPER_EPISODES, resolve_perturbations
from terl_wrappers.analysis.runs import task_name
from terl_wrappers.experiments.backends import readable_error

#: Flags the sweep sets for every run (:meth:`RunSpec.flags`); a sweep file may not set them,
#: nor their ``no-`` forms.
RESERVED_FLAGS: frozenset[str] = frozenset(
    {"env-id", "seed", "output-dir", "run-name", "resume", "progress"}
)
#: The folders and files of a sweep's output directory.
RUNS_DIR = "runs"
LOGS_DIR = "logs"
REPORT_DIR = "report"
STATE_FILE = "sweep_state.json"

_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
# A flag's name as tyro spells its fields (dots: nested dataclasses); no "=", no spaces.
_FLAG = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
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


def flag_name(key: str) -> str:
    """A flag's canonical name: dashes, no leading ``--``.

    Example:
        >>> flag_name("total_timesteps"), flag_name("--eval-every")
        ('total-timesteps', 'eval-every')
    """
    return key.removeprefix("--").replace("_", "-")


def _token_problem(name: str, value: Any) -> str | None:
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
        problem = _token_problem(name, value)
        if problem is not None:
            raise ValueError(f"{where}: {problem}")
        flags[name] = value
    return flags


def flag_tokens(name: str, value: Any) -> list[str]:
    """Command-line tokens of one flag, as tyro reads them.

    tyro parses command lines but does not write them: these rules are the inverse of its
    parsing for the values a TOML file holds. :meth:`SweepSpec.check_flags` has tyro read the
    tokens back with each script's ``Args``, so that what a script would not read is refused
    before any run starts.

    Example:
        >>> flag_tokens("alpha", 1e-05), flag_tokens("resume", True)
        (['--alpha', '1e-05'], ['--resume'])
        >>> flag_tokens("progress", False), flag_tokens("dims", [0, 1])
        (['--no-progress'], ['--dims', '0', '1'])

    Raises:
        ValueError: If the tokens would hold more than this flag (a value that starts with
            ``-``, a name with ``=``), or the value is a table.
    """
    problem = _token_problem(name, value)
    if problem is not None:
        raise ValueError(problem)
    if isinstance(value, bool):
        return [f"--{name}" if value else f"--no-{name}"]
    if isinstance(value, list | tuple):
        return [f"--{name}", *(str(v) for v in value)]
    return [f"--{name}", str(value)]


@dataclass(frozen=True)
class Override:
    """Flags for the runs that match (``None`` matches every method, task or seed)."""

    args: dict[str, Any]
    methods: tuple[str, ...] | None = None
    tasks: tuple[str, ...] | None = None
    seeds: tuple[int, ...] | None = None

    def matches(self, method: str, task: str, seed: int) -> bool:
        return (
            (self.methods is None or method in self.methods)
            and (self.tasks is None or task in self.tasks)
            and (self.seeds is None or seed in self.seeds)
        )


@dataclass(frozen=True)
class EvaluationSettings:
    """What ``terl sweep report`` evaluates per run (see :func:`evaluate_robustness`).

    Attributes:
        perturbations: Perturbation name -> levels (empty: only the unperturbed episodes).
        episodes: Episodes per run and level.
        seed: Reset seed of episode 0 of every block.
        max_episode_steps: Shorter episodes, or ``None`` for the task's own length.
    """

    perturbations: dict[str, tuple[float, ...]]
    episodes: int = PAPER_EPISODES
    seed: int = 0
    max_episode_steps: int | None = None


@dataclass(frozen=True)
class CompressionSettings:
    """How ``terl sweep report`` measures compressibility (see :func:`measure_compressibility`).

    Attributes:
        algorithm: ``"bzip2"`` (the paper), ``"zlib"`` or ``"lz4"``.
        decimals: Rounding of the trajectories before compressing.
        rollout_episodes: Roll each policy out this many episodes; ``None`` reads the run's
            final evaluation episodes (``eval_trajectories.npz``).
        seed: Reset seed of the first rollout episode.
        max_episode_steps: Shorter rollout episodes.
        exclude_tasks: Tasks (ids or short names) left out of the measure.
    """

    algorithm: str = "bzip2"
    decimals: int = 1
    rollout_episodes: int | None = None
    seed: int = 0
    max_episode_steps: int | None = None
    exclude_tasks: tuple[str, ...] = ()

    def includes(self, env_id: str) -> bool:
        """Whether runs of ``env_id`` are measured (``exclude_tasks`` holds ids or short names)."""
        return not {env_id, task_name(env_id)} & set(self.exclude_tasks)


@dataclass(frozen=True)
class Variant:
    """A method that runs another method's script with flags of its own (an ablation, say).

    Attributes:
        script: The script's name (``cleanrl_scripts/<script>.py``).
        args: Its flags, applied after ``[args]`` and before the overrides, dashed names.
    """

    script: str
    args: dict[str, Any]


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: a method's script on a task with a seed, and its flags.

    Attributes:
        method: The method's name, as the run folder and the analysis show it.
        env_id: The task (``--env-id``).
        seed: The training seed (``--seed``).
        args: The run's flags (``[args]``, the variant's and the matching overrides), dashed.
        script: The script's name (``cleanrl_scripts/<script>.py``); ``method`` when empty.
    """

    method: str
    env_id: str
    seed: int
    args: dict[str, Any]
    script: str = ""

    @property
    def script_name(self) -> str:
        """The script that trains this run (the method's own, or its variant's)."""
        return self.script or self.method

    @property
    def name(self) -> str:
        """The run's folder name, as the analysis tools read it: ``<task>__<method>__seed<n>``."""
        return f"{task_name(self.env_id)}__{self.method}__seed{self.seed}"

    def flags(self, output_dir: Path, *, resume: bool, threads: int) -> list[str]:
        """The script's arguments for this run, writing into ``output_dir/<name>/``."""
        tokens = [
            "--env-id",
            self.env_id,
            "--seed",
            str(self.seed),
            "--output-dir",
            str(output_dir),
            "--run-name",
            self.name,
            "--no-progress",
        ]
        tokens += self.arg_tokens(threads)
        if resume:
            tokens.append("--resume")
        return tokens

    def arg_tokens(self, threads: int) -> list[str]:
        """The run's flags from the sweep file, and ``--torch-threads`` unless they set it."""
        args = dict(self.args)
        args.setdefault("torch-threads", threads)
        return [token for name, value in args.items() for token in flag_tokens(name, value)]


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file (see the module's docstring for the format).

    Attributes:
        name: The sweep's name.
        methods: Script names (``cleanrl_scripts/<method>.py``) or names of ``variants``.
        tasks: Gymnasium ids.
        seeds: Training seeds.
        args: Flags of every run.
        overrides: Flags of matching runs, applied in order after ``args``.
        variants: Methods that run another script with their own flags, by name.
        output_dir: Where runs, logs, state and report go.
        scripts_dir: The scripts' folder, if the file names one (else found at run time).
        cpus: Cores per run.
        gpus: GPUs per run (Ray).
        max_attempts: Tries per run before it counts as failed.
        evaluation: Robustness settings of the report.
        compression: Compressibility settings of the report.
        source: The file it was read from.
    """

    name: str
    methods: tuple[str, ...]
    tasks: tuple[str, ...]
    seeds: tuple[int, ...]
    args: dict[str, Any] = field(default_factory=dict)
    overrides: tuple[Override, ...] = ()
    variants: dict[str, Variant] = field(default_factory=dict)
    output_dir: Path = Path("runs/sweeps")
    scripts_dir: Path | None = None
    cpus: int = 1
    gpus: float = 0.0
    max_attempts: int = 3
    evaluation: EvaluationSettings = field(
        default_factory=lambda: EvaluationSettings(resolve_perturbations(None))
    )
    compression: CompressionSettings = field(default_factory=CompressionSettings)
    source: Path | None = None

    @property
    def runs_dir(self) -> Path:
        """``output_dir/runs/``: one folder per run."""
        return self.output_dir / RUNS_DIR

    @property
    def logs_dir(self) -> Path:
        """``output_dir/logs/``: one log per job, every attempt appended."""
        return self.output_dir / LOGS_DIR

    @property
    def report_dir(self) -> Path:
        """``output_dir/report/``: what ``terl sweep report`` writes."""
        return self.output_dir / REPORT_DIR

    @property
    def state_path(self) -> Path:
        """``output_dir/sweep_state.json``: every job's status and attempts."""
        return self.output_dir / STATE_FILE

    def runs(self) -> list[RunSpec]:
        """Every run of the grid, with its merged flags: task-major, then seed, then method.

        Seeds come before methods so that a sweep stopped half-way has every method at its
        first seeds, a comparison already, rather than all seeds of its first methods.
        """
        runs = []
        for env_id in self.tasks:
            for seed in self.seeds:
                for method in self.methods:
                    variant = self.variants.get(method)
                    args = dict(self.args)
                    if variant is not None:
                        args.update(variant.args)
                    for override in self.overrides:
                        if override.matches(method, env_id, seed):
                            args.update(override.args)
                    script = variant.script if variant is not None else ""
                    runs.append(RunSpec(method, env_id, seed, args, script))
        return runs

    def check_scripts(self, scripts_dir: Path) -> None:
        """Check that every method's script is in ``scripts_dir``, without running any of them.

        Raises:
            FileNotFoundError: If a method's script is missing.
        """
        for script in dict.fromkeys(run.script_name for run in self.runs()):
            path = scripts_dir / f"{script}.py"
            if not path.is_file():
                raise FileNotFoundError(
                    f"no script {path} (methods are the file names in {scripts_dir}, or "
                    "[variants] of them)"
                )

    def check_flags(self, scripts_dir: Path) -> None:
        """Have each script's own parser read the command lines of its runs, as it will.

        A script whose flags are a class ``Args`` that it reads with ``tyro.cli(Args)`` under
        ``if __name__ == "__main__":`` (``cleanrl_scripts/``, ``examples/sb3_study.py``) is
        imported, and tyro parses each distinct command line of its runs with that class;
        a list given to a field that takes one value is refused first. Other scripts read
        their flags when their runs start (a usage error fails a run at once, without
        retries).

        Importing a script runs its top-level code: only check the flags of scripts you would
        run. :meth:`check_scripts` runs none of them.

        Args:
            scripts_dir: The folder of the methods' scripts.

        Raises:
            FileNotFoundError: If a method's script is missing.
            ValueError: If a script refuses the flags of some runs (tyro's message, the runs),
                or a script that would check them cannot be imported.
        """
        self.check_scripts(scripts_dir)
        groups: dict[str, dict[tuple[str, ...], list[RunSpec]]] = {}
        for run in self.runs():
            flags = tuple(run.arg_tokens(self.cpus))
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
                    command = runs[0].flags(self.runs_dir, resume=True, threads=self.cpus)
                    error = _tyro_refusal(args_class, command, prog=path.name)
                    if error is None:
                        continue
                    *hints, message = error.splitlines()  # tyro's message, then its hints
                    indented = "\n".join(f"  {line}" for line in (message, *hints))
                    problems.append(f"{path} refuses the flags of {names}{more}:\n{indented}")
        if problems:
            where = self.source if self.source is not None else f"sweep {self.name}"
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
