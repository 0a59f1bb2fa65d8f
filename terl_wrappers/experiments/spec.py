"""A sweep: its runs (a method's script on a task with a seed, and the run's flags) and settings.

:func:`~terl_wrappers.experiments.sweep_file.load_sweep` makes a :class:`SweepSpec` from a sweep
file (TOML); :meth:`SweepSpec.runs` lists its runs, each a :class:`RunSpec` whose
:meth:`~RunSpec.flags` are its script's command line. Before a sweep runs,
:meth:`SweepSpec.check_flags` has each script's own parser read the command lines of its runs
(:mod:`~terl_wrappers.experiments.script_flags`); :meth:`SweepSpec.check_scripts` only checks
that the scripts exist, and is what ``terl sweep run --dry-run`` does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from terl_wrappers.analysis.perturbations import resolve_perturbations
from terl_wrappers.analysis.robustness import PAPER_EPISODES
from terl_wrappers.analysis.runs import task_name
from terl_wrappers.experiments.flags import flag_tokens
from terl_wrappers.experiments.script_flags import check_run_flags

#: The folders and files of a sweep's output directory.
RUNS_DIR = "runs"
LOGS_DIR = "logs"
REPORT_DIR = "report"
STATE_FILE = "sweep_state.json"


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
    """What ``terl sweep report`` evaluates per run.

    See :func:`~terl_wrappers.analysis.robustness.evaluate_robustness`.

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
    """How ``terl sweep report`` measures compressibility.

    See :func:`~terl_wrappers.analysis.compression.measure_compressibility`.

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
    """A parsed sweep file (:mod:`~terl_wrappers.experiments.sweep_file` describes the format).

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
        check_run_flags(self, scripts_dir)
