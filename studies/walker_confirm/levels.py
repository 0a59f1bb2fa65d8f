"""Choose the confirmatory study's perturbation levels from SAC's policies alone.

The rule is the pre-registered one (docs/results/study_walker_confirm.md, "The perturbation
levels"): from a robustness CSV of the first study's SAC seeds at the search grids, the kept
fraction at each level is the mean over seeds of (perturbed mean return / the seed's own
unperturbed mean); for each loss of 10%, 30% and 50%, the level is where that fraction first
falls to 0.9, 0.7 and 0.5, going out from nominal, by linear interpolation between neighbouring
levels, rounded to two significant figures; the grid's last level where it never does.

    python studies/walker_confirm/levels.py SEARCH_CSV -o levels.md --json levels.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from terl_wrappers.analysis.robustness import BASELINE, read_results, run_means

#: Search grids, in the order they go out from nominal, per side (pre-registered).
SEARCH_GRIDS: dict[str, tuple[float, ...]] = {
    "mass_lighter": (0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2),
    "mass_heavier": (1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 4.0),
    "action_noise": (0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0),
    "obs_noise": (0.1, 0.2, 0.3, 0.4, 0.6, 0.8, 1.0, 1.5),
}
#: The perturbation of ``terl evaluate`` that each side of the search belongs to.
PERTURBATION = {
    "mass_lighter": "mass",
    "mass_heavier": "mass",
    "action_noise": "action_noise",
    "obs_noise": "obs_noise",
}
NOMINAL = {"mass": 1.0, "action_noise": 0.0, "obs_noise": 0.0}
LOSSES = (0.1, 0.3, 0.5)
SEARCH_EPISODES = 10
METHOD = "sac"


@dataclass(frozen=True)
class ChosenLevel:
    """One chosen level: the side searched, the loss it targets, and how it was found."""

    side: str
    loss: float
    level: float
    reached: bool


def significant(value: float, digits: int = 2) -> float:
    """``value`` rounded to ``digits`` significant figures (0 stays 0)."""
    if value == 0:
        return 0.0
    return round(value, digits - 1 - math.floor(math.log10(abs(value))))


def kept_fractions(csv_path: Path) -> dict[str, list[tuple[float, float]]]:
    """Per side of the search, ``(level, kept fraction)`` in the grid's order, nominal first.

    Raises:
        ValueError: If a SAC seed lacks its unperturbed episodes, a grid level, or has another
            number of episodes than the search's.
    """
    results = [r for r in read_results(csv_path) if r.method == METHOD]
    if not results:
        raise ValueError(f"{csv_path} holds no {METHOD!r} rows")
    counts: dict[tuple[str, str, float], int] = {}
    for r in results:
        key = (r.run, r.perturbation, round(r.level, 12))
        counts[key] = counts.get(key, 0) + 1
    wrong = sorted({f"{k[0]} {k[1]} {k[2]:g}" for k, n in counts.items() if n != SEARCH_EPISODES})
    if wrong:
        raise ValueError(f"{csv_path}: not {SEARCH_EPISODES} episodes at: {', '.join(wrong)}")
    tasks = sorted({r.task for r in results})
    if len(tasks) != 1:
        raise ValueError(f"{csv_path}: one task expected, found {', '.join(tasks)}")
    means = run_means(results)
    runs = sorted({r.run for r in results})
    baseline = {run: means.get((tasks[0], METHOD, run, BASELINE, 0.0)) for run in runs}
    missing = [run for run, value in baseline.items() if value is None]
    if missing:
        raise ValueError(f"{csv_path}: no unperturbed episodes for {', '.join(missing)}")
    curves: dict[str, list[tuple[float, float]]] = {}
    for side, grid in SEARCH_GRIDS.items():
        perturbation = PERTURBATION[side]
        points = [(NOMINAL[perturbation], 1.0)]
        for level in grid:
            per_seed = []
            for run in runs:
                value = means.get((tasks[0], METHOD, run, perturbation, round(level, 12)))
                if value is None:
                    raise ValueError(f"{csv_path}: {run} lacks {perturbation} at {level:g}")
                per_seed.append(value / baseline[run])
            points.append((level, sum(per_seed) / len(per_seed)))
        curves[side] = points
    return curves


def choose(curve: Sequence[tuple[float, float]], loss: float) -> tuple[float, bool]:
    """The level where the kept fraction first falls to ``1 - loss``, and whether it did."""
    target = 1.0 - loss
    for (level_a, kept_a), (level_b, kept_b) in itertools.pairwise(curve):
        if kept_b <= target:
            if kept_a == kept_b:
                return significant(level_b), True
            share = (kept_a - target) / (kept_a - kept_b)
            return significant(level_a + share * (level_b - level_a)), True
    return curve[-1][0], False


def choose_all(curves: Mapping[str, Sequence[tuple[float, float]]]) -> list[ChosenLevel]:
    return [
        ChosenLevel(side, loss, *choose(curves[side], loss))
        for side in SEARCH_GRIDS
        for loss in LOSSES
    ]


def markdown(curves: Mapping[str, Sequence[tuple[float, float]]], chosen: Sequence[ChosenLevel]):
    lines = ["| side | level | kept fraction (mean of SAC seeds 1-3) |", "| --- | --- | --- |"]
    for side, points in curves.items():
        lines += [f"| {side} | {level:g} | {kept:.3f} |" for level, kept in points]
    lines += ["", "| side | loss | chosen level | reached within the grid |"]
    lines += ["| --- | --- | --- | --- |"]
    for c in chosen:
        reached = "yes" if c.reached else "no (the grid's last level)"
        lines.append(f"| {c.side} | {c.loss:.0%} | {c.level:g} | {reached} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("search", type=Path, help="robustness CSV of the search (terl evaluate)")
    parser.add_argument("-o", "--output", type=Path, help="write the Markdown tables here")
    parser.add_argument("--json", type=Path, help="write the chosen levels here")
    args = parser.parse_args(argv)
    if not args.search.is_file():
        parser.error(f"{args.search}: no such file (run studies/walker_confirm/run.sh levels)")
    try:
        curves = kept_fractions(args.search)
    except ValueError as err:
        parser.error(str(err))
    chosen = choose_all(curves)
    text = markdown(curves, chosen)
    sys.stdout.write(text)
    if args.output:
        args.output.write_text(text)
    if args.json:
        args.json.write_text(json.dumps([asdict(c) for c in chosen], indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
