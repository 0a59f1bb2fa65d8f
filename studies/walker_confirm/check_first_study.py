"""The evaluation's check against the first study: the same episodes, the same returns?

docs/results/study_walker_confirm.md promises it: on the paper's levels, the first study's
policies (seeds 1-3 of its arms) are evaluated again with the same reset seeds, so their returns
should equal that study's committed CSV (docs/results/study_walker/walker/robustness.csv).
Prints how many of the shared episodes are identical, and the largest difference of the others,
absolute and relative to the return.

    python studies/walker_confirm/check_first_study.py evaluation/robustness.csv \\
        docs/results/study_walker/walker/robustness.csv
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from terl_wrappers.analysis.robustness import read_results


def compare_returns(new: Path, old: Path) -> str:
    """One line: the episodes both CSVs hold, how many are identical, the largest difference."""

    def returns(path: Path) -> dict[tuple[str, str, float, int], float]:
        return {
            (r.run, r.perturbation, round(r.level, 12), r.episode): r.episode_return
            for r in read_results(path)
        }

    ours, theirs = returns(new), returns(old)
    shared = sorted(ours.keys() & theirs.keys())
    if not shared:
        raise ValueError(f"{new} and {old} share no episode (run, perturbation, level, episode)")
    differing = [key for key in shared if ours[key] != theirs[key]]
    line = f"{len(shared)} episodes in both: {len(shared) - len(differing)} identical"
    if differing:
        worst = max(differing, key=lambda key: abs(ours[key] - theirs[key]))
        diff = abs(ours[worst] - theirs[worst])
        relative = diff / max(abs(theirs[worst]), 1.0)
        line += (
            f"; {len(differing)} differ, the most by {diff:.3g} ({relative:.2g} of the return; "
            f"{worst[0]} {worst[1]} {worst[2]:g} episode {worst[3]})"
        )
    return line


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("new", type=Path, help="this study's robustness CSV")
    parser.add_argument("old", type=Path, help="the first study's robustness CSV")
    args = parser.parse_args(argv)
    for path in (args.new, args.old):
        if not path.is_file():
            parser.error(f"{path}: no such file")
    try:
        print(compare_returns(args.new, args.old))
    except ValueError as err:
        parser.error(str(err))
    return 0


if __name__ == "__main__":
    sys.exit(main())
