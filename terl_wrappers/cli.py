"""The ``terl`` command: robustness sweeps, compressibility, plots, tables and videos of runs.

Every subcommand is a thin layer over :mod:`terl_wrappers.analysis`; ``terl <command> --help``
says what it reads and writes. A *run* is a folder written by a training script
(``runs/<task>__<script>__seed<seed>/`` with ``model.pt``, ``eval_trajectories.npz``,
``summary.json`` and TensorBoard logs); wherever runs are expected, a folder above run folders
(``runs/``) stands for every run below it.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Collection, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from terl_wrappers.analysis.runs import RunInfo

#: Exit status for bad inputs (missing files, bad values), as argparse uses for bad arguments.
EXIT_USAGE = 2

_RUNS_HELP = (
    "run folders, files in them, or folders above run folders (searched recursively), "
    "e.g. runs/ or runs/walker-walk__sac_terl__seed1"
)


def _formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.RawDescriptionHelpFormatter(prog, max_help_position=32, width=100)


def _count(rows: Sequence[Any]) -> str:
    runs = len({r.run for r in rows})
    return f"{len(rows)} episode{'s' * (len(rows) != 1)} of {runs} run{'s' * (runs != 1)}"


class _Stop:
    """Ctrl-C, or a SIGTERM (``kill``; a job started in the background ignores Ctrl-C's
    SIGINT), as one ``KeyboardInterrupt``: the command stops cleanly either way."""

    def __init__(self) -> None:
        self.how = "interrupted"
        self.exit_status = 128 + signal.SIGINT

    @contextlib.contextmanager
    def on_sigterm(self) -> Iterator[None]:
        def stop(signum: int, frame: object) -> None:
            self.how, self.exit_status = "stopped (SIGTERM)", 128 + signum
            raise KeyboardInterrupt

        if threading.current_thread() is not threading.main_thread():
            yield  # only the main thread may set handlers
            return
        previous = signal.signal(signal.SIGTERM, stop)
        try:
            yield
        finally:
            signal.signal(signal.SIGTERM, previous)


class _SkippedRuns:
    """Collects the runs a command skips (a file it cannot load), reporting each as it goes."""

    def __init__(self, command: str) -> None:
        self.command = command
        self.names: list[str] = []

    def __call__(self, run: RunInfo, err: Exception) -> None:
        from tqdm import tqdm

        self.names.append(run.run)
        # Through tqdm, so that a progress bar on the terminal is not torn apart.
        tqdm.write(f"terl {self.command}: skipped {run.run}: {err}", file=sys.stderr)

    def exit_status(self) -> int:
        """0, or 1 after a summary line if a run was skipped."""
        if not self.names:
            return 0
        print(
            f"terl {self.command}: {len(self.names)} run{'s' * (len(self.names) != 1)} "
            f"skipped, their files could not be read (see above): {', '.join(self.names)}",
            file=sys.stderr,
        )
        return 1


def _add_evaluate(sub: argparse._SubParsersAction, arguments: bool) -> None:
    p = sub.add_parser(
        "evaluate",
        help="zero-shot robustness of trained policies under physics changes, pushes and faults",
        formatter_class=_formatter,
        description=(
            "Evaluate each run's model.pt (deterministic actions) without perturbation and under\n"
            "every level of the chosen perturbations, --episodes episodes per level, and append\n"
            "one row per episode to a CSV:\n\n"
            "  run,task,method,seed,perturbation,level,episode,return,length\n\n"
            "perturbation is none (level 0.0) or one of (identity level in brackets):\n"
            # Only for `terl evaluate --help`: the registry's import pulls in the analysis.
            + (_perturbation_lines() if arguments else "")
            + "\n--grid picks the levels: paper (the default: mass, action_noise, obs_noise at\n"
            "the paper's levels) or stress (every perturbation at an easy, a medium and a hard\n"
            "level, where a walking SAC policy loses about 10%, 30% and 50% of its return).\n"
            "--perturbations picks some of the grid's; --mass-scales, --action-sigmas,\n"
            "--obs-sigmas and --levels NAME=L1,L2 give a perturbation other levels.\n\n"
            "Finished (run, perturbation, level) blocks are written as they complete:\n"
            "rerunning the same command after an interruption skips them. Episode i of every\n"
            "block is reset with seed --seed + i, which also seeds the random perturbations.\n"
            "The CSV's settings (--seed, --max-episode-steps, --env-id, --stochastic), each\n"
            "perturbation's definition and a hash of each model.pt are kept in\n"
            "<csv>.settings.json: a rerun with other settings is refused, and a run trained\n"
            "again is evaluated again. A run whose model.pt cannot be read is reported and\n"
            "skipped (exit status 1 at the end)."
        ),
        epilog=(
            "examples:\n"
            "  terl evaluate runs/ -o results/robustness.csv             # the paper's protocol\n"
            "  terl evaluate runs/ --grid stress -o results/stress.csv   # every perturbation\n"
            "  terl evaluate runs/ --perturbations mass --mass-scales 0.5 2 --episodes 5\n"
            "  terl evaluate runs/ --perturbations friction delay --levels friction=0.5,0.2 \\\n"
            "      --levels delay=1,3 --episodes 5\n"
            "next: terl tables --robustness results/robustness.csv; "
            "terl plot robustness results/robustness.csv"
        ),
    )
    if not arguments:
        return
    from terl_wrappers.analysis.perturbations import GRIDS, PERTURBATIONS
    from terl_wrappers.analysis.robustness import (
        ACTION_NOISE_SIGMAS,
        MASS_SCALES,
        OBSERVATION_NOISE_SIGMAS,
        PAPER_EPISODES,
    )

    p.add_argument("runs", nargs="+", help=_RUNS_HELP + " (each needs model.pt)")
    p.add_argument(
        "-o", "--output", default="robustness.csv", help="the CSV (default: %(default)s)"
    )
    p.add_argument(
        "--grid",
        choices=tuple(GRIDS),
        default="paper",
        help="the levels: paper (the paper's 3 perturbations) or stress (all, easy/medium/hard)",
    )
    p.add_argument(
        "--perturbations",
        nargs="+",
        choices=tuple(PERTURBATIONS),
        metavar="NAME",
        help="some perturbations (default: every one of --grid): " + ", ".join(PERTURBATIONS),
    )
    p.add_argument(
        "--levels",
        action="append",
        type=_levels_arg,
        default=[],
        metavar="NAME=L1,L2",
        help="levels of one perturbation instead of the grid's (repeatable), e.g. push=0.5,1",
    )
    fmt = " ".join(f"{v:g}" for v in MASS_SCALES)
    p.add_argument(
        "--mass-scales", nargs="+", type=float, metavar="S", help=f"mass scales (paper: {fmt})"
    )
    fmt = " ".join(f"{v:g}" for v in ACTION_NOISE_SIGMAS)
    p.add_argument(
        "--action-sigmas",
        nargs="+",
        type=float,
        metavar="SIGMA",
        help=f"action-noise sigmas, relative to half the action range (paper: {fmt})",
    )
    fmt = " ".join(f"{v:g}" for v in OBSERVATION_NOISE_SIGMAS)
    p.add_argument(
        "--obs-sigmas",
        nargs="+",
        type=float,
        metavar="SIGMA",
        help=f"observation-noise sigmas (paper: {fmt})",
    )
    p.add_argument(
        "--episodes", type=int, default=PAPER_EPISODES, help="episodes per level (default: 30)"
    )
    p.add_argument("--seed", type=int, default=0, help="reset seed of episode 0 (default: 0)")
    p.add_argument("--max-episode-steps", type=int, help="shorter episodes, for quick checks")
    p.add_argument("--env-id", help="evaluate on this task instead of each policy's own")
    p.add_argument("--no-baseline", action="store_true", help="skip the unperturbed episodes")
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch CPU threads (default: 1, fastest for one observation at a time)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="worker processes evaluating blocks at once (default: 1; the rows are the same "
        "for any number)",
    )
    p.set_defaults(handler=_evaluate)


def _perturbation_lines() -> str:
    """The help's list of perturbations: name, identity level and what the level is."""
    from terl_wrappers.analysis.perturbations import PERTURBATIONS

    return "".join(
        f"  {name:<18} ({p.identity:g}) {p.definition.replace(', seed=reset seed', '')}\n"
        for name, p in PERTURBATIONS.items()
    )


def _levels_arg(text: str) -> tuple[str, tuple[float, ...]]:
    """``NAME=L1,L2,...`` of --levels, as ``(name, levels)``."""
    name, sep, values = text.partition("=")
    try:
        levels = tuple(float(v) for v in values.split(",") if v.strip())
    except ValueError:
        levels = ()
    if not sep or not name or not levels:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not NAME=LEVELS (e.g. friction=0.5,0.2: a perturbation and its "
            "levels, comma-separated numbers)"
        )
    return name.strip(), levels


def _evaluation_grid(args: argparse.Namespace) -> dict[str, tuple[float, ...]]:
    """Perturbation -> levels from --grid, --perturbations and the explicit level flags."""
    from terl_wrappers.analysis.perturbations import PERTURBATIONS, grid_levels

    grid = grid_levels(args.grid)
    explicit: dict[str, tuple[float, ...]] = {}
    for flag, name, levels in (
        ("--mass-scales", "mass", args.mass_scales),
        ("--action-sigmas", "action_noise", args.action_sigmas),
        ("--obs-sigmas", "obs_noise", args.obs_sigmas),
        *(("--levels", name, levels) for name, levels in args.levels),
    ):
        if levels is None:
            continue
        if name not in PERTURBATIONS:
            raise ValueError(
                f"--levels {name}=...: unknown perturbation {name!r}; known: "
                + ", ".join(PERTURBATIONS)
            )
        if name in explicit:
            raise ValueError(f"{flag}: the levels of {name} are given twice; give them once")
        explicit[name] = tuple(levels)
    names = args.perturbations if args.perturbations is not None else list(grid)
    left_out = [name for name in explicit if name not in names]
    if left_out:
        among = (
            "--perturbations leaves out"
            if args.perturbations is not None
            else f"the {args.grid} grid does not evaluate ({', '.join(grid)})"
        )
        raise ValueError(
            f"levels are given for {', '.join(left_out)}, which {among}: name "
            f"{'it' if len(left_out) == 1 else 'them'} in --perturbations (or drop the levels)"
        )
    missing = [name for name in names if name not in explicit and name not in grid]
    if missing:
        raise ValueError(
            f"the {args.grid} grid has no levels for {', '.join(missing)}: give them with "
            f"--levels {missing[0]}=L1,L2, or use --grid stress"
        )
    return {name: explicit.get(name) or grid[name] for name in dict.fromkeys(names)}


def _evaluate(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis.robustness import (
        EvaluationInUse,
        evaluate_robustness,
        read_results,
    )

    grids = _evaluation_grid(args)
    skipped = _SkippedRuns("evaluate")
    stop = _Stop()
    try:
        with stop.on_sigterm():
            path = evaluate_robustness(
                args.runs,
                grids,
                episodes=args.episodes,
                output=args.output,
                seed=args.seed,
                max_episode_steps=args.max_episode_steps,
                env_id=args.env_id,
                baseline=not args.no_baseline,
                deterministic=not args.stochastic,
                progress=not args.no_progress,
                threads=args.torch_threads,
                on_bad_run=skipped,
                jobs=args.jobs,
            )
    except KeyboardInterrupt:
        print(
            f"terl evaluate: {stop.how}; the finished blocks are in {args.output}: run the "
            "same command again to evaluate the rest",
            file=sys.stderr,
        )
        return stop.exit_status
    except EvaluationInUse as err:
        print(f"terl evaluate: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    rows = read_results(path)
    print(f"{path}: {_count(rows)}")
    return skipped.exit_status()


def _add_compress(sub: argparse._SubParsersAction, arguments: bool) -> None:
    p = sub.add_parser(
        "compress",
        help="compressibility of state-action trajectories (the paper's bzip2 measure)",
        formatter_class=_formatter,
        description=(
            "Round each episode's state-action trajectory to --decimals, save it as .npy bytes,\n"
            "compress it, and write one row per episode to a CSV:\n\n"
            "  run,task,method,seed,episode,length,raw_bytes,compressed_bytes,algorithm,"
            "decimals\n\n"
            "Trajectories come from each run's eval_trajectories.npz, or, with\n"
            "--rollout-episodes N, from N fresh episodes of its model.pt (the paper: 30).\n"
            "Prints the sizes normalized per task by the largest method (lower = simpler).\n"
            "The CSV is written anew each time. A run whose file cannot be read is reported\n"
            "and left out (exit status 1 at the end)."
        ),
        epilog=(
            "examples:\n"
            "  terl compress runs/ -o results/compression.csv\n"
            "  terl compress runs/ --rollout-episodes 30 --algorithm lz4\n"
            "next: terl plot compression results/compression.csv"
        ),
    )
    if not arguments:
        return
    from terl_wrappers.analysis.compression import COMPRESSORS

    p.add_argument("runs", nargs="+", help=_RUNS_HELP)
    p.add_argument(
        "-o", "--output", default="compression.csv", help="the CSV (default: %(default)s)"
    )
    p.add_argument(
        "--algorithm",
        choices=tuple(COMPRESSORS),
        default="bzip2",
        help="compressor (default: bzip2; lz4 is LZ-SAC's)",
    )
    p.add_argument("--decimals", type=int, default=1, help="rounding (default: 1)")
    p.add_argument("--rollout-episodes", type=int, help="roll model.pt out instead of reading npz")
    p.add_argument("--seed", type=int, default=0, help="reset seed of the first rollout episode")
    p.add_argument("--max-episode-steps", type=int, help="shorter rollout episodes")
    p.set_defaults(handler=_compress)


def _compress(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis.compression import measure_compressibility, read_compression
    from terl_wrappers.analysis.tables import compression_table

    skipped = _SkippedRuns("compress")
    path = measure_compressibility(
        args.runs,
        args.output,
        algorithm=args.algorithm,
        decimals=args.decimals,
        rollout_episodes=args.rollout_episodes,
        seed=args.seed,
        max_episode_steps=args.max_episode_steps,
        on_bad_run=skipped,
    )
    rows = read_compression(path)
    print(f"{path}: {_count(rows)}\n")
    if rows:
        print(compression_table(rows))
    return skipped.exit_status()


def _add_smoothness(sub: argparse._SubParsersAction, arguments: bool) -> None:
    p = sub.add_parser(
        "smoothness",
        help="smoothness and regularity of each run's actions (CAPS, jerk, periodicity, ...)",
        formatter_class=_formatter,
        description=(
            "Measure each episode of each run's final evaluation (eval_trajectories.npz), its\n"
            "actions brought to [-1, 1]: CAPS smoothness, mean |a_t - a_t-1|, mean jerk, the\n"
            "share of power above half the Nyquist frequency, bzip2 / lz4 / zlib bytes per step\n"
            "of the rounded actions, and the height and lag of the first autocorrelation peak\n"
            "(docs/analysis.md has the equations). One row per episode:\n\n"
            "  run,task,method,seed,episode,length,dt,caps_smoothness,...,periodicity_lag\n\n"
            "Prints each method's means over runs with 90% intervals. A run that cannot be\n"
            "read is reported and left out (exit status 1 at the end)."
        ),
        epilog="example:\n  terl smoothness runs/ -o results/smoothness.csv",
    )
    if not arguments:
        return
    p.add_argument("runs", nargs="+", help=_RUNS_HELP + " (each needs eval_trajectories.npz)")
    p.add_argument(
        "-o", "--output", default="smoothness.csv", help="the CSV (default: %(default)s)"
    )
    p.add_argument("--decimals", type=int, default=1, help="rounding before compression (1)")
    p.set_defaults(handler=_smoothness)


def _smoothness(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis.smoothness import (
        measure_smoothness,
        read_smoothness,
        summarize_smoothness,
    )

    skipped = _SkippedRuns("smoothness")
    path = measure_smoothness(args.runs, args.output, decimals=args.decimals, on_bad_run=skipped)
    rows = read_smoothness(path)
    print(f"{path}: {_count(rows)}\n")
    if rows:
        print(summarize_smoothness(rows))
    return skipped.exit_status()


def _add_import_sb3(sub: argparse._SubParsersAction, arguments: bool) -> None:
    p = sub.add_parser(
        "import-sb3",
        help="make a run folder of a Stable-Baselines3 model, for every terl command",
        formatter_class=_formatter,
        description=(
            "Copy an SB3 model file (SAC, TD3, DDPG, PPO, A2C; saved with model.save) into a\n"
            "run folder OUTPUT/<task>__<method>__seed<seed>/ that terl evaluate, compress,\n"
            "predictability, smoothness, tables and video read like the scripts' runs: the\n"
            "model, a model.pt pointing at it, and a final evaluation of --eval-episodes\n"
            "deterministic episodes (eval_trajectories.npz, summary.json). Needs the sb3 extra."
        ),
        epilog=(
            "example:\n  terl import-sb3 my_sac.zip --env-id dm_control/walker-walk-v0 "
            "--method my_sac --seed 1 -o runs/\nnext: terl evaluate runs/ -o robustness.csv"
        ),
    )
    if not arguments:
        return
    p.add_argument("model", help="the SB3 model file (.zip)")
    p.add_argument("--env-id", required=True, help="the task it was trained on")
    p.add_argument("--method", required=True, help="its name in tables (e.g. my_sac)")
    p.add_argument("--seed", type=int, required=True, help="its training seed (a run per seed)")
    p.add_argument("-o", "--output", default="runs", help="folder of run folders (%(default)s)")
    p.add_argument("--eval-episodes", type=int, default=10, help="final evaluation (10)")
    p.set_defaults(handler=_import_sb3)


def _import_sb3(args: argparse.Namespace) -> int:
    from terl_wrappers.rl.external import import_sb3_run

    folder = import_sb3_run(
        args.model,
        args.env_id,
        args.output,
        method=args.method,
        seed=args.seed,
        eval_episodes=args.eval_episodes,
    )
    print(f"{folder}: {args.model} as run {folder.name}")
    return 0


def _add_predictability(sub: argparse._SubParsersAction, arguments: bool) -> None:
    p = sub.add_parser(
        "predictability",
        help="bits per step of each run's actions, own and shared predictor",
        formatter_class=_formatter,
        description=(
            "Per task, train one shared predictor q(a_t | z_t, z_t+1, a_t-1) on the first half\n"
            "of every run's final evaluation episodes (eval_trajectories.npz) and score the\n"
            "second half: bits per step, -log2 q averaged over steps (lower = more predictable).\n"
            "TERL runs are scored under their own predictor too. The shared predictor compares\n"
            "methods; a run's own predictor does not (each learned on its own policy). One row\n"
            "per run:\n\n  run,task,method,seed,own_bits,shared_bits,steps\n\n"
            "A run that cannot be scored (a file it cannot read, sizes not its task's, NaN or\n"
            "infinite numbers) is reported and left out (exit status 1 at the end)."
        ),
        epilog=(
            "example:\n  terl predictability runs/ -o results/predictability.csv\n"
            "next: terl compare --robustness results/robustness.csv --predictability "
            "results/predictability.csv --method sac_terl --baseline sac"
        ),
    )
    if not arguments:
        return
    p.add_argument("runs", nargs="+", help=_RUNS_HELP + " (each needs eval_trajectories.npz)")
    p.add_argument(
        "-o", "--output", default="predictability.csv", help="the CSV (default: %(default)s)"
    )
    p.add_argument(
        "--epochs", type=float, default=20.0, help="passes of each shared predictor (%(default)s)"
    )
    p.add_argument("--seed", type=int, default=0, help="seeds the shared predictors (%(default)s)")
    p.set_defaults(handler=_predictability)


def _predictability(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis.predictability import (
        measure_predictability,
        predictability_table,
        write_predictability,
    )

    skipped = _SkippedRuns("predictability")
    results = measure_predictability(
        args.runs, epochs=args.epochs, seed=args.seed, on_bad_run=skipped
    )
    path = write_predictability(results, args.output)
    print(f"{path}: {len(results)} run(s)\n")
    print(predictability_table(results))
    return skipped.exit_status()


def _add_plot(sub: argparse._SubParsersAction, arguments: bool) -> None:
    p = sub.add_parser(
        "plot",
        help="figures: learning curves, robustness, action trajectories, compression, smoothness",
        formatter_class=_formatter,
        description=(
            "Draw one of the paper's figures. Each writes -o/--output with every suffix of\n"
            "--formats (default: .png and .svg) and prints the paths."
        ),
        epilog=(
            "examples:\n"
            "  terl plot learning runs/ -o figures/learning_curves\n"
            "  terl plot robustness results/robustness.csv -o figures/robustness\n"
            "  terl plot actions runs/walker-walk__* -o figures/actions_walker --steps 200\n"
            "  terl plot compression results/compression.csv -o figures/compression\n"
            "  terl plot smoothness results/smoothness.csv -o figures/smoothness"
        ),
    )
    if not arguments:
        return
    kinds = p.add_subparsers(dest="kind", required=True, metavar="FIGURE")

    def common(q: argparse.ArgumentParser, default: str) -> None:
        q.add_argument(
            "-o", "--output", default=default, help="figure path, suffix optional (%(default)s)"
        )
        q.add_argument(
            "--formats", nargs="+", default=["png", "svg"], help="file formats (png svg)"
        )

    q = kinds.add_parser(
        "learning",
        help="evaluation return vs steps from TensorBoard logs, mean and 90%% CI over seeds",
        formatter_class=_formatter,
        description="One panel per task, one line per method, shaded 90% CI over seeds (t).",
    )
    q.add_argument("runs", nargs="+", help=_RUNS_HELP + " (each needs TensorBoard events)")
    q.add_argument("--tag", default="eval/return", help="scalar to plot (default: %(default)s)")
    common(q, "learning_curves")
    q.set_defaults(handler=_plot_learning)

    q = kinds.add_parser(
        "robustness",
        help="normalized return vs perturbation level, averaged over tasks (paper's figure)",
        formatter_class=_formatter,
        description=(
            "Per task, returns are divided by the best method's unperturbed mean; points are\n"
            "averages over seeds and tasks with 90% CIs. Input: a CSV of terl evaluate."
        ),
    )
    q.add_argument("results", help="robustness CSV written by terl evaluate")
    common(q, "robustness")
    q.set_defaults(handler=_plot_robustness)

    q = kinds.add_parser(
        "actions",
        help="action trajectories of each method side by side (one task)",
        formatter_class=_formatter,
        description=(
            "Columns: methods (lowest seed of each); rows: action dimensions; from each run's\n"
            "eval_trajectories.npz."
        ),
    )
    q.add_argument("runs", nargs="+", help=_RUNS_HELP + " (one task; each needs the npz)")
    q.add_argument("--dims", nargs="+", type=int, help="action dimensions (default: 0 1 2)")
    q.add_argument("--steps", type=int, default=250, help="steps shown (default: %(default)s)")
    q.add_argument("--episode", type=int, default=0, help="evaluation episode (default: 0)")
    common(q, "action_trajectories")
    q.set_defaults(handler=_plot_actions)

    q = kinds.add_parser(
        "compression",
        help="normalized compressed trajectory size per method (bars)",
        formatter_class=_formatter,
        description="Per task and averaged over tasks. Input: a CSV of terl compress.",
    )
    q.add_argument("results", help="compression CSV written by terl compress")
    common(q, "compression")
    q.set_defaults(handler=_plot_compression)

    q = kinds.add_parser(
        "smoothness",
        help="smoothness measures of the evaluation actions per method (bars, 90%% CI)",
        formatter_class=_formatter,
        description=(
            "One panel per measure (CAPS, mean |delta a|, jerk, high-frequency share, bytes per\n"
            "step, periodicity), bars per method grouped by task: the mean over runs of each\n"
            "run's mean over its episodes, whiskers the 90% CI over runs. Input: a CSV of\n"
            "terl smoothness."
        ),
    )
    q.add_argument("results", help="smoothness CSV written by terl smoothness")
    q.add_argument("--metrics", nargs="+", metavar="NAME", help="some measures (default: all)")
    common(q, "smoothness")
    q.set_defaults(handler=_plot_smoothness)


def _print_paths(paths: Sequence[Path]) -> int:
    for path in paths:
        print(path)
    return 0


def _plot_learning(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis.plots import plot_learning_curves

    return _print_paths(
        plot_learning_curves(args.runs, args.output, tag=args.tag, formats=args.formats)
    )


def _plot_robustness(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis.plots import plot_robustness

    return _print_paths(plot_robustness(args.results, args.output, formats=args.formats))


def _plot_actions(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis.plots import plot_action_trajectories

    paths = plot_action_trajectories(
        args.runs,
        args.output,
        dims=args.dims,
        steps=args.steps,
        episode=args.episode,
        formats=args.formats,
    )
    return _print_paths(paths)


def _plot_compression(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis.plots import plot_compression

    return _print_paths(plot_compression(args.results, args.output, formats=args.formats))


def _plot_smoothness(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis.plots import plot_smoothness

    paths = plot_smoothness(args.results, args.output, metrics=args.metrics, formats=args.formats)
    return _print_paths(paths)


def _add_tables(sub: argparse._SubParsersAction, arguments: bool) -> None:
    p = sub.add_parser(
        "tables",
        help="Markdown tables: scores, performance kept, compressibility, smoothness",
        formatter_class=_formatter,
        description=(
            "Write every table the inputs allow into one Markdown file:\n"
            "  --runs         scores: final evaluation return (summary.json), mean ± 90% CI\n"
            "                 over seeds (Student t), best per task in bold;\n"
            "  --robustness   performance kept under each perturbation the CSV holds (mass\n"
            "                 change, action noise, ...), in % of the unperturbed return (and\n"
            "                 scores, without --runs);\n"
            "  --compression  normalized compressed trajectory size per task and on average;\n"
            "  --smoothness   each smoothness measure (terl smoothness) per task and method,\n"
            "                 mean over runs ± 90% CI (Student t)."
        ),
        epilog=(
            "example:\n  terl tables --runs runs/ --robustness results/robustness.csv "
            "--compression results/compression.csv \\\n"
            "      --smoothness results/smoothness.csv -o results/tables.md"
        ),
    )
    if not arguments:
        return
    p.add_argument("--runs", nargs="+", help=_RUNS_HELP + " (each needs summary.json)")
    p.add_argument("--robustness", help="robustness CSV written by terl evaluate")
    p.add_argument("--compression", help="compression CSV written by terl compress")
    p.add_argument("--smoothness", help="smoothness CSV written by terl smoothness")
    p.add_argument("-o", "--output", default="tables.md", help="Markdown file (%(default)s)")
    p.add_argument(
        "--pooled",
        action="store_true",
        help="performance kept as a ratio of returns pooled over tasks (default: mean of ratios)",
    )
    p.add_argument("--print", action="store_true", help="also print the tables")
    p.set_defaults(handler=_tables)


def _tables(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis.tables import write_tables

    inputs = (args.runs, args.robustness, args.compression, args.smoothness)
    if all(given is None for given in inputs):
        raise ValueError("give at least one of --runs, --robustness, --compression, --smoothness")
    path = write_tables(
        args.output,
        robustness=args.robustness,
        runs=args.runs,
        compression=args.compression,
        pooled=args.pooled,
        smoothness=args.smoothness,
    )
    if args.print:
        print(path.read_text())
    print(path)
    return 0


def _add_compare(sub: argparse._SubParsersAction, arguments: bool) -> None:
    p = sub.add_parser(
        "compare",
        help="one method against another: differences with 90%% CIs over seeds, and verdicts",
        formatter_class=_formatter,
        description=(
            "Per run (seed): unperturbed return and performance kept under each perturbation\n"
            "(--robustness), bzip2 bytes per trajectory (--compression), bits per step under\n"
            "the shared predictor (--predictability). Prints mean(METHOD) - mean(BASELINE)\n"
            "per metric with Welch's 90% interval: better or worse when the whole interval\n"
            "lies on one side of zero, else cannot be told.\n\n"
            "Runs evaluated on different levels or episode counts (an interrupted or a second\n"
            "terl evaluate) are refused, naming what differs; --common-levels compares on what\n"
            "all of them have instead, and says so. A metric or a run left out (bits that are\n"
            "not finite, an unperturbed return that is not positive) is named on stderr."
        ),
        epilog=(
            "example (the files terl sweep report writes):\n  terl compare --robustness "
            "report/robustness.csv --compression report/compression.csv \\\n"
            "    --predictability report/predictability.csv --method sac_terl --baseline sac"
        ),
    )
    if not arguments:
        return
    from terl_wrappers.analysis.comparison import METRICS

    p.add_argument("--robustness", required=True, help="robustness CSV (terl evaluate)")
    p.add_argument("--compression", help="compression CSV (terl compress)")
    p.add_argument("--predictability", help="predictability CSV (terl predictability)")
    p.add_argument("--method", required=True, help="the method compared, e.g. sac_terl")
    p.add_argument("--baseline", required=True, help="the method it is compared with, e.g. sac")
    p.add_argument(
        "--metrics",
        nargs="+",
        choices=list(METRICS),
        metavar="METRIC",
        help=f"of {', '.join(METRICS)} (default: every one the inputs hold)",
    )
    p.add_argument("--task", help="the task, if the CSVs hold several (e.g. walker-walk)")
    p.add_argument(
        "--common-levels",
        action="store_true",
        help="compare on the levels and episodes every run of both methods has (and say which) "
        "instead of refusing runs evaluated on different ones",
    )
    p.add_argument("-o", "--output", help="also write the table to this Markdown file")
    p.add_argument(
        "--confidence", type=float, default=0.9, help="the intervals' level (%(default)s)"
    )
    p.add_argument(
        "--bootstrap",
        action="store_true",
        help="also rliable's measures: each method's interquartile mean and the probability of "
        "improvement, with stratified bootstrap intervals (refused below 5 seeds a method)",
    )
    p.add_argument(
        "--allow-few-seeds",
        action="store_true",
        help="with --bootstrap: compute below 5 seeds anyway (the intervals come out too narrow)",
    )
    p.set_defaults(handler=_compare)


def _compare(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis import read_compression, read_results
    from terl_wrappers.analysis.bootstrap import MIN_BOOTSTRAP_SEEDS
    from terl_wrappers.analysis.comparison import (
        METRICS,
        bootstrap_table,
        check_evaluations,
        compare,
        comparison_table,
        restrict_to_common,
        run_metrics,
    )
    from terl_wrappers.analysis.predictability import read_predictability
    from terl_wrappers.io import atomic_write_text

    if args.allow_few_seeds and not args.bootstrap:
        raise ValueError("--allow-few-seeds goes with --bootstrap")
    results = read_results(args.robustness)
    note = ""
    if args.common_levels:
        results, note = restrict_to_common(results, args.method, args.baseline, task=args.task)
    runs = run_metrics(
        results,
        read_compression(args.compression) if args.compression else (),
        read_predictability(args.predictability) if args.predictability else (),
    )
    # By default, the metrics that both methods' runs hold.
    sides = (args.method, args.baseline)
    scope = [r for r in runs if r.method in sides and args.task in (None, r.task)]
    held = [{n for r in scope if r.method == m for n in r.values} for m in sides]
    metrics = args.metrics or [name for name in METRICS if name in held[0] & held[1]]
    _say_what_is_left_out(args, scope, metrics)
    if not metrics:
        raise ValueError(f"the inputs hold no metric of both {args.method!r} and {args.baseline!r}")
    # Every metric's mismatched levels in one message, before any comparison.
    check_evaluations(runs, args.method, args.baseline, metrics, task=args.task)
    table = comparison_table(
        [
            compare(runs, args.method, args.baseline, m, task=args.task, confidence=args.confidence)
            for m in metrics
        ]
    )
    text = f"{note}\n\n{table}" if note else table
    if args.bootstrap:
        comparisons = [
            compare(runs, args.method, args.baseline, m, task=args.task, confidence=args.confidence)
            for m in metrics
        ]
        fewest = min(len(v) for c in comparisons for v in (c.method_values, c.baseline_values))
        if fewest < MIN_BOOTSTRAP_SEEDS and args.allow_few_seeds:
            print(
                f"terl compare: --allow-few-seeds: {fewest} seed(s) in a method; bootstrap "
                "intervals this small understate the uncertainty (Welch's above does not)",
                file=sys.stderr,
            )
        text += "\n" + bootstrap_table(comparisons, allow_few_seeds=args.allow_few_seeds)
    print(text, end="")
    if args.output:
        atomic_write_text(args.output, text)
        print(args.output)
    return 0


def _say_what_is_left_out(
    args: argparse.Namespace, scope: Sequence[Any], metrics: Sequence[str]
) -> None:
    """Name on stderr each run left out of a compared metric, and each metric not compared.

    A metric is not compared by default when a method has no run with it; said where a run's
    inputs held its data (``RunMetrics.missing``), another run has it, or its file was given.
    """
    from terl_wrappers.analysis.comparison import METRICS

    given = {"compressed_bytes": args.compression, "shared_bits": args.predictability}
    for name, metric in METRICS.items():
        why = [f"{r.run}: {r.missing[name]}" for r in scope if name in r.missing]
        if name in metrics:
            for reason in why:
                print(f"terl compare: left out of {metric.label}: {reason}", file=sys.stderr)
            continue
        has = any(name in r.values for r in scope)
        if args.metrics or not (why or has or given.get(name)):
            continue
        lacking = [
            m
            for m in (args.method, args.baseline)
            if not any(name in r.values for r in scope if r.method == m)
        ]
        said = "; ".join([*(f"no run of {m!r} has it" for m in lacking), *why])
        print(f"terl compare: {metric.label} not compared: {said}", file=sys.stderr)


def _add_video(sub: argparse._SubParsersAction, arguments: bool) -> None:
    p = sub.add_parser(
        "video",
        help="gait videos (MP4/GIF) and a filmstrip PNG of trained policies",
        formatter_class=_formatter,
        description=(
            "Roll each run's model.pt out (deterministic actions) and render it offscreen.\n"
            "-o ending in .mp4 or .gif writes that file (one run); otherwise -o is a folder\n"
            "that receives <run>.<--format> for every run. --filmstrip PATH also writes one\n"
            "image with a row of frames per run (the paper's gait comparison)."
        ),
        epilog=(
            "examples:\n"
            "  terl video runs/walker-walk__sac_terl__seed1 -o figures/terl_walker.mp4\n"
            "  terl video runs/walker-walk__*__seed1 -o videos/ --format gif "
            "--filmstrip figures/gaits.png"
        ),
    )
    if not arguments:
        return
    p.add_argument("runs", nargs="+", help=_RUNS_HELP + " (each needs model.pt)")
    p.add_argument("-o", "--output", default="videos", help="video file or folder (%(default)s)")
    p.add_argument("--format", choices=("mp4", "gif"), default="mp4", help="when -o is a folder")
    p.add_argument("--steps", type=int, default=500, help="env steps (default: %(default)s)")
    p.add_argument("--every", type=int, help="steps per frame (default: real time at ~30 fps)")
    p.add_argument("--width", type=int, default=480, help="pixels (default: %(default)s)")
    p.add_argument("--height", type=int, default=360, help="pixels (default: %(default)s)")
    p.add_argument("--camera-id", type=int, help="camera (default: 0 on dm_control)")
    p.add_argument("--seed", type=int, default=0, help="reset seed (default: 0)")
    p.add_argument("--env-id", help="render on this task instead of the policy's own")
    p.add_argument("--no-video", action="store_true", help="only the filmstrip")
    p.add_argument("--filmstrip", help="also write a filmstrip image here (.png)")
    p.add_argument("--frames", type=int, default=8, help="filmstrip frames per run (8)")
    p.add_argument("--frame-every", type=int, default=5, help="filmstrip steps between frames (5)")
    p.add_argument("--start", type=int, default=100, help="filmstrip first step (100)")
    p.set_defaults(handler=_video)


def _video(args: argparse.Namespace) -> int:
    from terl_wrappers.analysis.runs import POLICY_FILE, find_runs
    from terl_wrappers.analysis.video import filmstrip, render_rollout, save_video

    if args.no_video and args.filmstrip is None:
        raise ValueError("--no-video without --filmstrip writes nothing")
    runs = find_runs(args.runs, needs=POLICY_FILE)
    if not args.no_video:
        output = Path(args.output)
        single = output.suffix.lower() in (".mp4", ".gif")
        if single and len(runs) > 1:
            raise ValueError(f"-o {output} names one video, but there are {len(runs)} runs")
        for run in runs:
            rollout = render_rollout(
                run,
                steps=args.steps,
                every=args.every,
                width=args.width,
                height=args.height,
                camera_id=args.camera_id,
                seed=args.seed,
                env_id=args.env_id,
            )
            path = output if single else output / f"{run.run}.{args.format}"
            save_video(rollout.frames, path, rollout.fps)
            print(f"{path}: {len(rollout.frames)} frames at {rollout.fps:.1f} fps")
    if args.filmstrip is not None:
        path = filmstrip(
            [run.policy_path for run in runs],
            args.filmstrip,
            frames=args.frames,
            every=args.frame_every,
            start=args.start,
            camera_id=args.camera_id,
            seed=args.seed,
        )
        print(path)
    return 0


def _add_sweep(sub: argparse._SubParsersAction, arguments: bool) -> None:
    p = sub.add_parser(
        "sweep",
        help="a grid of training runs (methods x tasks x seeds) on a local pool or Ray",
        formatter_class=_formatter,
        description=(
            "Train every run of a sweep file (TOML: methods, tasks, seeds, the scripts' flags,\n"
            "per-task overrides, evaluation grids), see where it stands, and turn the finished\n"
            "runs into the paper's tables and figures. The output directory (the file's\n"
            "output_dir, or --output-dir) gets runs/, logs/, report/ and sweep_state.json.\n\n"
            "A stopped sweep continues where it stopped: finished runs are skipped,\n"
            "interrupted ones resume from their checkpoints, failed ones are retried up to\n"
            "max_attempts times and then recorded as failed with their error."
        ),
        epilog=(
            "examples:\n"
            "  terl sweep run sweeps/small.toml                 # local pool, all cores\n"
            "  terl sweep run sweeps/paper.toml --backend ray --address auto\n"
            "  terl sweep status sweeps/small.toml\n"
            "  terl sweep report sweeps/small.toml              # report/README.md"
        ),
    )
    if not arguments:
        return
    actions = p.add_subparsers(dest="action", required=True, metavar="ACTION")

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("sweep", help="the sweep file (TOML), e.g. sweeps/small.toml")
        q.add_argument("--output-dir", help="instead of the file's output_dir")

    def backend(q: argparse.ArgumentParser) -> None:
        q.add_argument(
            "--backend", choices=("local", "ray"), default="local", help="(default: local)"
        )
        q.add_argument(
            "--jobs", type=int, help="local: jobs at a time (default: cores // resources.cpus)"
        )
        q.add_argument("--address", help="ray: cluster address (auto, HOST:6379, ray://HOST:10001)")
        q.add_argument("--ray-cpus", type=int, help="ray without --address: CPUs of local Ray")
        q.add_argument("--max-attempts", type=int, help="instead of the file's max_attempts")
        q.add_argument("--retry-failed", action="store_true", help="give failed jobs new attempts")
        q.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    q = actions.add_parser(
        "run",
        help="train every run that is not finished",
        formatter_class=_formatter,
        description=(
            "Start, resume or skip each run of the grid; exit status 1 if a run failed for\n"
            "good (terl sweep status shows why)."
        ),
    )
    common(q)
    backend(q)
    q.add_argument("--scripts-dir", help="the scripts' folder (default: the checkout's)")
    q.add_argument(
        "--dry-run",
        action="store_true",
        help=(
            "print the commands, run nothing: no script is imported either, so the scripts' "
            "parsers do not check the flags (a real run has them checked before any run starts)"
        ),
    )
    q.set_defaults(handler=_sweep_run)

    q = actions.add_parser(
        "status",
        help="how many runs are done, running, pending or failed, and the errors",
        formatter_class=_formatter,
        description="Read the sweep's state and run folders; runs nothing.",
    )
    common(q)
    q.add_argument("--json", action="store_true", help="one JSON object per run instead")
    q.set_defaults(handler=_sweep_status)

    q = actions.add_parser(
        "report",
        help="evaluate finished runs (robustness, compression); the paper's tables, figures",
        formatter_class=_formatter,
        description=(
            "Run the robustness and compression evaluations of every finished run (one job\n"
            "per run on the backend; done ones are kept), merge them, and write tables.md,\n"
            "the figures and README.md into <output_dir>/report/."
        ),
    )
    common(q)
    backend(q)
    q.set_defaults(handler=_sweep_report)


def _sweep_spec(args: argparse.Namespace) -> Any:
    import dataclasses

    from terl_wrappers.experiments import load_sweep

    spec = load_sweep(args.sweep)
    changes: dict[str, Any] = {}
    if args.output_dir is not None:
        changes["output_dir"] = Path(args.output_dir)
    if getattr(args, "max_attempts", None) is not None:
        if args.max_attempts < 1:
            raise ValueError("--max-attempts must be positive")
        changes["max_attempts"] = args.max_attempts
    return dataclasses.replace(spec, **changes)


def _sweep_backend(args: argparse.Namespace, cpus: int) -> Any:
    from terl_wrappers.experiments import LocalBackend, RayBackend

    if args.backend == "local":
        if args.address is not None or args.ray_cpus is not None:
            raise ValueError("--address and --ray-cpus are options of --backend ray")
        return LocalBackend(jobs=args.jobs, cpus=cpus)
    if args.jobs is not None:
        raise ValueError("--jobs is an option of --backend local (Ray schedules by resources)")
    try:
        return RayBackend(address=args.address, num_cpus=args.ray_cpus)
    except ImportError as err:
        raise ValueError(str(err)) from err


def _sweep_run(args: argparse.Namespace) -> int:
    from terl_wrappers.experiments import run_sweep
    from terl_wrappers.experiments.runner import plan_text

    spec = _sweep_spec(args)
    if args.dry_run:
        print(plan_text(spec, args.scripts_dir))
        return 0
    backend = _sweep_backend(args, spec.cpus)
    try:
        result = run_sweep(
            spec,
            backend,
            scripts_dir=args.scripts_dir,
            retry_failed=args.retry_failed,
            progress=not args.no_progress,
            argv=args.argv,
        )
    finally:
        backend.close()
    print(result.summary(spec))
    return 0 if result.ok else 1


def _sweep_status(args: argparse.Namespace) -> int:
    import json

    from terl_wrappers.experiments import SweepState
    from terl_wrappers.experiments.runner import status_text, sweep_status
    from terl_wrappers.experiments.state import driver_active

    spec = _sweep_spec(args)
    active = driver_active(spec.output_dir)
    rows = sweep_status(
        spec, SweepState.load(spec.state_path, sweep=spec.name), driver_running=active
    )
    if args.json:
        for row in rows:
            print(json.dumps(row.record()))
    else:
        print(status_text(spec, rows, driver_running=active))
    return 0


def _sweep_report(args: argparse.Namespace) -> int:
    from terl_wrappers.experiments import build_report

    spec = _sweep_spec(args)
    backend = _sweep_backend(args, 1)
    try:
        readme, result = build_report(
            spec,
            backend,
            progress=not args.no_progress,
            argv=args.argv,
            retry_failed=args.retry_failed,
        )
    finally:
        backend.close()
    print(readme)
    if result.failed:
        print(f"evaluation failed for: {', '.join(result.failed)}", file=sys.stderr)
    return 0 if result.ok else 1


_COMMANDS: dict[str, Callable[[argparse._SubParsersAction, bool], None]] = {
    "evaluate": _add_evaluate,
    "compress": _add_compress,
    "plot": _add_plot,
    "tables": _add_tables,
    "predictability": _add_predictability,
    "smoothness": _add_smoothness,
    "import-sb3": _add_import_sb3,
    "compare": _add_compare,
    "video": _add_video,
    "sweep": _add_sweep,
}
"""Each subcommand, by what adds it (with its arguments, or only with its one-line help)."""


def build_parser(commands: Collection[str] | None = None) -> argparse.ArgumentParser:
    """The ``terl`` argument parser.

    Args:
        commands: The subcommands that get their arguments (``None``: all); the others have
            only their one-line help, which is all ``terl --help`` shows. ``evaluate`` and
            ``compress`` take their defaults from the analysis modules, whose imports (torch,
            MuJoCo) take seconds: :func:`main` builds only the subcommand it runs.
    """
    parser = argparse.ArgumentParser(
        prog="terl",
        formatter_class=_formatter,
        description="Robustness sweeps, compressibility, plots, tables and videos of trained runs."
        "\n\nA run is a folder a training script wrote (runs/<task>__<script>__seed<seed>/);\n"
        "a folder above run folders stands for all of them.",
        epilog=(
            "the whole chain on a folder of runs:\n"
            "  terl evaluate runs/ -o results/robustness.csv\n"
            "  terl evaluate runs/ --grid stress -o results/stress.csv  # every perturbation\n"
            "  terl compress runs/ -o results/compression.csv\n"
            "  terl predictability runs/ -o results/predictability.csv\n"
            "  terl smoothness runs/ -o results/smoothness.csv\n"
            "  terl tables --runs runs/ --robustness results/robustness.csv "
            "--compression results/compression.csv --smoothness results/smoothness.csv "
            "-o results/tables.md\n"
            "  terl compare --robustness results/robustness.csv --method sac_terl --baseline sac\n"
            "  terl plot learning runs/ -o figures/learning_curves\n"
            "  terl plot robustness results/robustness.csv -o figures/robustness\n"
            "  terl plot smoothness results/smoothness.csv -o figures/smoothness\n"
            "  terl video runs/walker-walk__sac_terl__seed1 -o figures/terl_walker.mp4\n"
            "a whole grid, trained and reported (the sweep file names methods, tasks, seeds):\n"
            "  terl sweep run sweeps/small.toml && terl sweep report sweeps/small.toml\n"
            "terl COMMAND --help explains each command's inputs and outputs."
        ),
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, add in _COMMANDS.items():
        add(sub, commands is None or name in commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``terl`` with ``argv`` (default: ``sys.argv[1:]``); returns the exit status.

    Bad arguments exit through argparse (status 2); a missing file or folder, or a bad value
    found later, prints ``terl <command>: error: ...`` and returns 2.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser(commands=argv[:1]).parse_args(argv)
    args.argv = argv
    # Here, not above: --help and usage errors need not import the sweeps (and torch).
    from terl_wrappers.experiments.state import SweepError

    try:
        return int(args.handler(args))
    except (FileNotFoundError, FileExistsError, ValueError, SweepError) as err:
        print(f"terl {args.command}: error: {err}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
