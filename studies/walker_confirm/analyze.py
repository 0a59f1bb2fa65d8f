"""The confirmatory walker study's primary analysis, as pre-registered.

docs/results/study_walker_confirm.md fixes it: H1 `sac_terl` keeps more under mass change than
`sac`; H2 `sac_terl`'s trajectories compress to fewer bzip2 bytes than `sac`'s; H3 `sac_terl`
keeps more under mass change than `sac_terl_alpha0`. Each seed is one sample; Welch's one-sided
tests, Holm over the three, at a family-wise 0.05; "holds" where ``d > 0`` is shown, "does not
hold" where ``d >= D`` (the smallest effect of interest) is excluded, else "cannot be told".
Beside each verdict: leave one seed out, and the new seeds (4-10) alone.

    python studies/walker_confirm/analyze.py --robustness robustness.csv \\
        --compression compression.csv --levels levels.json -o primary.md
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terl_wrappers.analysis.compression import read_compression
from terl_wrappers.analysis.robustness import BASELINE, EpisodeResult, read_results
from terl_wrappers.analysis.stats import CONFIDENCE, difference_ci, holm, welch_p_greater

#: Family-wise error rate of the primary family (one-sided; the 90% two-sided interval's ends).
FAMILY_ALPHA = 0.05
EPISODES = 30
NEW_SEEDS = range(4, 11)


@dataclass(frozen=True)
class Hypothesis:
    """``d = sign * (mean(method) - mean(baseline))``; the hypothesis says ``d > 0``."""

    name: str
    method: str
    baseline: str
    metric: str
    sign: int
    smallest_effect: float
    statement: str


HYPOTHESES = (
    Hypothesis(
        "H1", "sac_terl", "sac", "kept_mass", 1, 3.0,
        "`sac_terl` keeps more of its return under mass change than `sac`",
    ),
    Hypothesis(
        "H2", "sac_terl", "sac", "bzip2_bytes", -1, 1000.0,
        "`sac_terl`'s trajectories compress to fewer bzip2 bytes than `sac`'s",
    ),
    Hypothesis(
        "H3", "sac_terl", "sac_terl_alpha0", "kept_mass", 1, 3.0,
        "`sac_terl` keeps more under mass change than `sac_terl_alpha0`",
    ),
)  # fmt: skip


@dataclass(frozen=True)
class Verdict:
    hypothesis: Hypothesis
    n_method: int
    n_baseline: int
    difference: float
    half_width: float
    p_holds: float
    p_holds_adjusted: float
    p_not: float
    p_not_adjusted: float
    verdict: str


def study_mass_levels(levels_json: Path) -> list[float]:
    """The six chosen mass levels of ``levels.json`` (studies/walker_confirm/levels.py)."""
    chosen = json.loads(levels_json.read_text())
    mass = sorted(c["level"] for c in chosen if c["side"].startswith("mass_"))
    if len(mass) != 6:
        raise ValueError(f"{levels_json}: 6 mass levels expected, found {len(mass)}")
    return mass


def episode_returns(
    rows: Sequence[EpisodeResult],
) -> dict[tuple[str, int], dict[tuple[str, float], list[float]]]:
    """(method, seed) -> (perturbation, level to 12 digits) -> the block's episode returns.

    Raises:
        ValueError: If a run has no seed (each seed is one sample).
    """
    returns: dict[tuple[str, int], dict[tuple[str, float], list[float]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for r in rows:
        if r.seed is None:
            raise ValueError(f"run {r.run} has no seed")
        returns[(r.method, r.seed)][(r.perturbation, round(r.level, 12))].append(r.episode_return)
    return returns


def bzip2_bytes(compression: Path) -> dict[tuple[str, int], float]:
    """(method, seed) -> mean bzip2 bytes per trajectory over its 30 rolled-out trajectories.

    Raises:
        ValueError: If a row is not bzip2 at 1 decimal, or a run has other than 30 trajectories.
    """
    sizes: dict[tuple[str, int], list[int]] = defaultdict(list)
    for c in read_compression(compression):
        if c.algorithm != "bzip2" or c.decimals != 1:
            raise ValueError(f"{compression}: {c.run} is {c.algorithm} at {c.decimals} decimals")
        if c.seed is not None:
            sizes[(c.method, c.seed)].append(c.compressed_bytes)
    for (method, seed), values in sizes.items():
        if len(values) != EPISODES:
            raise ValueError(f"{compression}: {method} seed {seed} has {len(values)} trajectories")
    return {run: float(np.mean(values)) for run, values in sizes.items()}


def per_run_metrics(
    robustness: Path, compression: Path, mass_levels: Sequence[float]
) -> dict[str, dict[int, dict[str, float]]]:
    """Method -> seed -> {kept_mass, bzip2_bytes}: every run with all it needs.

    Raises:
        ValueError: If a run has no seed, lacks a study mass level or its baseline, has other
            than 30 episodes at one, or its compression rows are not bzip2 at 1 decimal.
    """
    wanted = [(BASELINE, 0.0)] + [("mass", round(level, 12)) for level in mass_levels]
    metrics: dict[str, dict[int, dict[str, float]]] = defaultdict(dict)
    for (method, seed), blocks in sorted(episode_returns(read_results(robustness)).items()):
        problems = [
            f"{p} {level:g}: {len(blocks.get((p, level), []))} episodes"
            for p, level in wanted
            if len(blocks.get((p, level), [])) != EPISODES
        ]
        if problems:
            raise ValueError(
                f"{method} seed {seed}: not {EPISODES} episodes at " + "; ".join(problems)
            )
        base = float(np.mean(blocks[(BASELINE, 0.0)]))
        kept = [100 * float(np.mean(blocks[key])) / base for key in wanted[1:]]
        metrics[method][seed] = {"kept_mass": float(np.mean(kept))}
    for (method, seed), size in bzip2_bytes(compression).items():
        metrics[method].setdefault(seed, {})["bzip2_bytes"] = size
    return metrics


def _samples(
    metrics: Mapping[str, Mapping[int, Mapping[str, float]]],
    method: str,
    metric: str,
    seeds: Sequence[int] | None,
    leave_out: tuple[str, int] | None = None,
) -> np.ndarray:
    return np.array(
        [
            values[metric]
            for seed, values in sorted(metrics.get(method, {}).items())
            if metric in values and (seeds is None or seed in seeds) and (method, seed) != leave_out
        ]
    )


def judge(
    metrics: Mapping[str, Mapping[int, Mapping[str, float]]],
    seeds: Sequence[int] | None = None,
    leave_out: tuple[str, int] | None = None,
) -> list[Verdict]:
    """The verdicts of H1-H3 on the given seeds (all by default), Holm over the family."""
    raw = []
    for h in HYPOTHESES:
        a = _samples(metrics, h.method, h.metric, seeds, leave_out)
        b = _samples(metrics, h.baseline, h.metric, seeds, leave_out)
        # Signed so that the hypothesis says d > 0: for H2 the baseline's bytes minus TERL's.
        x, y = (a, b) if h.sign > 0 else (b, a)
        d, half = difference_ci(x, y, CONFIDENCE)
        p_holds = welch_p_greater(x, y)
        p_not = welch_p_greater(y, x, margin=-h.smallest_effect)  # tests d >= D
        raw.append((h, len(a), len(b), d, half, p_holds, p_not))
    holds_adjusted = holm([r[5] for r in raw])
    not_adjusted = holm([r[6] for r in raw])
    verdicts = []
    for (h, na, nb, d, half, p_holds, p_not), ph, pn in zip(
        raw, holds_adjusted, not_adjusted, strict=True
    ):
        if ph <= FAMILY_ALPHA:
            verdict = "holds"
        elif pn <= FAMILY_ALPHA:
            verdict = "does not hold"
        else:
            verdict = "cannot be told"
        verdicts.append(Verdict(h, na, nb, d, half, p_holds, ph, p_not, pn, verdict))
    return verdicts


def leave_one_out(metrics: Mapping[str, Mapping[int, Mapping[str, float]]]) -> dict[str, str]:
    """Per hypothesis: how many of its pair's seeds, left out one at a time, change the verdict."""
    full = {v.hypothesis.name: v.verdict for v in judge(metrics)}
    summary = {}
    for h in HYPOTHESES:
        runs = [(m, s) for m in (h.method, h.baseline) for s in sorted(metrics.get(m, {}))]
        changed = []
        for run in runs:
            verdict = next(v for v in judge(metrics, leave_out=run) if v.hypothesis == h).verdict
            if verdict != full[h.name]:
                changed.append(f"{run[0]} seed {run[1]} ({verdict})")
        summary[h.name] = f"{len(changed)} of {len(runs)}" + (
            ": " + ", ".join(changed) if changed else ""
        )
    return summary


def _p(value: float) -> str:
    return "-" if math.isnan(value) else f"{value:.3g}"


def markdown(metrics: Mapping[str, Mapping[int, Mapping[str, float]]]) -> str:
    lines = [
        "| | hypothesis | n | d [90% CI] | p (holds), Holm | p (does not hold), Holm | verdict |"
        " leave one seed out: verdicts changed |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    loso = leave_one_out(metrics)
    for v in judge(metrics):
        h = v.hypothesis
        lines.append(
            f"| **{h.name}** | {h.statement} | {v.n_method}, {v.n_baseline} | "
            f"{v.difference:+.3g} [{v.difference - v.half_width:.3g}, "
            f"{v.difference + v.half_width:.3g}] | {_p(v.p_holds)}, {_p(v.p_holds_adjusted)} | "
            f"{_p(v.p_not)}, {_p(v.p_not_adjusted)} | **{v.verdict}** | {loso[h.name]} |"
        )
    lines += ["", "New seeds only (4-10), a check:", ""]
    lines += ["| | n | d [90% CI] | p (holds), Holm | verdict |", "| --- | --- | --- | --- | --- |"]
    for v in judge(metrics, seeds=list(NEW_SEEDS)):
        lines.append(
            f"| {v.hypothesis.name} | {v.n_method}, {v.n_baseline} | {v.difference:+.3g} "
            f"[{v.difference - v.half_width:.3g}, {v.difference + v.half_width:.3g}] | "
            f"{_p(v.p_holds)}, {_p(v.p_holds_adjusted)} | {v.verdict} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robustness", type=Path, required=True, help="terl evaluate's CSV")
    parser.add_argument("--compression", type=Path, required=True, help="terl compress's CSV")
    parser.add_argument("--levels", type=Path, required=True, help="levels.json of levels.py")
    parser.add_argument("-o", "--output", type=Path, help="also write the tables here")
    args = parser.parse_args(argv)
    for path in (args.robustness, args.compression, args.levels):
        if not path.is_file():
            parser.error(f"{path}: no such file")
    try:
        metrics = per_run_metrics(args.robustness, args.compression, study_mass_levels(args.levels))
    except ValueError as err:
        parser.error(str(err))
    text = markdown(metrics)
    sys.stdout.write(text)
    if args.output:
        args.output.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
