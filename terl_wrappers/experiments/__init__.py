"""Experiment sweeps: a grid of training runs on a local pool or a Ray cluster, and its report.

* :mod:`~terl_wrappers.experiments.sweep_file`: the sweep file (TOML): methods x tasks x seeds,
  the scripts' flags, per-task overrides, resources, evaluation grids, each value checked;
* :mod:`~terl_wrappers.experiments.spec`: the sweep it describes: its runs, their flags and
  settings (:mod:`~terl_wrappers.experiments.flags`: a flag's name and command-line tokens);
* :mod:`~terl_wrappers.experiments.script_flags`: each script's own parser (tyro) reads the
  command lines of its runs before any starts;
* :mod:`~terl_wrappers.experiments.backends`: :class:`LocalBackend` (a process pool, each run
  pinned to its cores) and :class:`RayBackend` (one Ray task per run);
* :mod:`~terl_wrappers.experiments.runner`: :func:`run_sweep`: skip finished runs, resume
  interrupted ones from their checkpoints, retry failed ones a bounded number of times;
* :mod:`~terl_wrappers.experiments.state`: the state file, written atomically;
* :mod:`~terl_wrappers.experiments.report`: :func:`build_report`: robustness and compression
  evaluations of every finished run, the paper's tables and figures.

``terl sweep run|status|report`` (:mod:`terl_wrappers.cli`) is the command line of all this.
"""

from terl_wrappers.experiments.backends import (
    Job,
    LocalBackend,
    Outcome,
    RayBackend,
    find_scripts_dir,
)
from terl_wrappers.experiments.report import build_report, finished_runs
from terl_wrappers.experiments.runner import SweepResult, run_sweep
from terl_wrappers.experiments.spec import (
    CompressionSettings,
    EvaluationSettings,
    RunSpec,
    SweepSpec,
)
from terl_wrappers.experiments.state import SweepError, SweepState
from terl_wrappers.experiments.sweep_file import load_sweep, parse_sweep

__all__ = [
    "CompressionSettings",
    "EvaluationSettings",
    "Job",
    "LocalBackend",
    "Outcome",
    "RayBackend",
    "RunSpec",
    "SweepError",
    "SweepResult",
    "SweepSpec",
    "SweepState",
    "build_report",
    "find_scripts_dir",
    "finished_runs",
    "load_sweep",
    "parse_sweep",
    "run_sweep",
]
