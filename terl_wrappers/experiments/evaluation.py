"""One finished run's evaluations for the report: robustness and compressibility, into CSVs.

``terl sweep report`` runs this module as one job per run (on the sweep's backend)::

    python -m terl_wrappers.experiments.evaluation RUN_FOLDER --settings JSON \\
        --robustness report/robustness/RUN.csv [--compression report/compression/RUN.csv]

``JSON`` holds the sweep's ``evaluation`` and ``compression`` settings
(:func:`settings_json`). The robustness CSV resumes block by block
(:func:`~terl_wrappers.analysis.robustness.evaluate_robustness`); the compression CSV is
written atomically.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from terl_wrappers.experiments.spec import CompressionSettings, EvaluationSettings


def settings_json(evaluation: EvaluationSettings, compression: CompressionSettings) -> str:
    """The settings of :func:`main`, as one JSON string.

    Example:
        >>> text = settings_json(EvaluationSettings({"mass": (0.5,)}, episodes=2),
        ...                      CompressionSettings())
        >>> json.loads(text)["evaluation"]
        {'perturbations': {'mass': [0.5]}, 'episodes': 2, 'seed': 0, 'max_episode_steps': None}
    """
    return json.dumps(
        {
            "evaluation": dataclasses.asdict(evaluation),
            "compression": dataclasses.asdict(compression),
        },
        sort_keys=False,
    )


def evaluate_run(
    run: str | Path,
    evaluation: EvaluationSettings,
    compression: CompressionSettings | None,
    robustness_csv: str | Path,
    compression_csv: str | Path | None,
) -> None:
    """Evaluate one run: robustness into ``robustness_csv``, compressibility (if asked)."""
    from terl_wrappers.analysis.compression import measure_compressibility
    from terl_wrappers.analysis.robustness import evaluate_robustness

    evaluate_robustness(
        [run],
        evaluation.perturbations or {},
        evaluation.episodes,
        robustness_csv,
        seed=evaluation.seed,
        max_episode_steps=evaluation.max_episode_steps,
        progress=False,
        threads=1,
    )
    if compression is not None and compression_csv is not None:
        measure_compressibility(
            [run],
            compression_csv,
            algorithm=compression.algorithm,
            decimals=compression.decimals,
            rollout_episodes=compression.rollout_episodes,
            seed=compression.seed,
            max_episode_steps=compression.max_episode_steps,
        )


def main(argv: Sequence[str] | None = None) -> int:
    """The module's command line (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="python -m terl_wrappers.experiments.evaluation", description=__doc__.split("\n")[0]
    )
    parser.add_argument("run", help="the run folder (with model.pt)")
    parser.add_argument("--settings", required=True, help="JSON of settings_json()")
    parser.add_argument("--robustness", required=True, help="robustness CSV to write")
    parser.add_argument("--compression", help="compression CSV to write (omit to skip)")
    args = parser.parse_args(argv)
    settings = json.loads(args.settings)
    raw = settings["evaluation"]
    evaluation = EvaluationSettings(
        perturbations={k: tuple(v) for k, v in raw["perturbations"].items()},
        episodes=raw["episodes"],
        seed=raw["seed"],
        max_episode_steps=raw["max_episode_steps"],
    )
    raw = settings["compression"]
    compression = CompressionSettings(**{**raw, "exclude_tasks": tuple(raw["exclude_tasks"])})
    evaluate_run(args.run, evaluation, compression, args.robustness, args.compression)
    return 0


if __name__ == "__main__":
    sys.exit(main())
