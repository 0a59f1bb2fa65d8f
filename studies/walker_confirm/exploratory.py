"""The confirmatory walker study's exploratory analyses (so labelled wherever they appear).

docs/results/study_walker_confirm.md lists them: everything that is not H1-H3. Each arm pair is
compared on each metric by the first study's rule, Welch's 90% interval with no correction for
the many comparisons: "better" or "worse" where the whole interval lies on one side of zero,
else "cannot be told". None of them is a confirmation. Written to FOLDER:

- exploratory.md: per-arm means, the pairs' comparisons, and every seed's metrics;
- degradation.png/svg: return against level for every perturbation level evaluated, per arm,
  with 90% intervals over seeds (normalized by the best arm's unperturbed mean: the paper's
  aggregate, which on one task changes the scale only);
- paper_aggregate.png/svg: the same at the paper's levels alone.

With --smoothness and --predictability (added after the primary results were seen), the
actions of each run's final training evaluation (eval_trajectories.npz, 10 episodes) join the
metrics: four smoothness measures of `terl smoothness` and bits per step under a predictor
shared by a family of arms (`terl predictability`, one CSV per family: the scripts' arms, the
SB3 arms).

    python studies/walker_confirm/exploratory.py --robustness robustness.csv \\
        --compression compression.csv --levels levels.json -o FOLDER \\
        [--smoothness smoothness.csv --predictability predictability.csv predictability_sb3.csv]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
from collections import defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terl_wrappers.analysis.perturbations import PAPER_GRIDS
from terl_wrappers.analysis.plots import plot_robustness
from terl_wrappers.analysis.predictability import read_predictability
from terl_wrappers.analysis.robustness import BASELINE, EpisodeResult, read_results
from terl_wrappers.analysis.smoothness import read_smoothness, run_means
from terl_wrappers.analysis.stats import CONFIDENCE, difference_ci, mean_ci


def _load_analyze():
    """analyze.py beside this file: the primary analysis, whose reading of the CSVs this shares.

    It is a script, not a package module, so it is loaded by its path.
    """
    spec = importlib.util.spec_from_file_location(
        "walker_confirm_analyze", Path(__file__).with_name("analyze.py")
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


analyze = _load_analyze()
EPISODES = analyze.EPISODES
#: The arms, in the page's order, and the pairs compared (method, baseline).
ARMS = ("sac", "sac_terl", "sac_terl_alpha0", "sac_terl_strong", "sb3_sac", "sb3_sac_terl")
PAIRS = (
    ("sac_terl", "sac"),
    ("sac_terl", "sac_terl_alpha0"),
    ("sac_terl_alpha0", "sac"),
    ("sac_terl_strong", "sac"),
    ("sb3_sac_terl", "sb3_sac"),
)
#: The comparisons that are H1-H3: judged by analyze.py (primary.md), not here.
PRIMARY = {
    ("sac_terl", "sac", "kept_mass_study"): "H1",
    ("sac_terl", "sac", "bzip2_bytes"): "H2",
    ("sac_terl", "sac_terl_alpha0", "kept_mass_study"): "H3",
}
#: levels.json's sides -> the perturbation they are levels of.
SIDES = {
    "mass_lighter": "mass",
    "mass_heavier": "mass",
    "action_noise": "action_noise",
    "obs_noise": "obs_noise",
}


@dataclass(frozen=True)
class Metric:
    """A per-seed metric: performance kept over ``blocks`` (a level given twice counts twice),
    or, without blocks, the unperturbed return or bzip2 bytes per trajectory (by ``key``)."""

    key: str
    label: str
    higher_is_better: bool
    blocks: tuple[tuple[str, float], ...] = ()


def metrics_of(levels_json: Path) -> list[Metric]:
    """The exploratory metrics, their levels from the study's ``levels.json``."""
    chosen = json.loads(levels_json.read_text())
    study: dict[str, list[float]] = defaultdict(list)
    for c in chosen:
        study[SIDES[c["side"]]].append(round(float(c["level"]), 12))
    if len(study["mass"]) != 6:
        raise ValueError(f"{levels_json}: 6 mass levels expected, found {len(study['mass'])}")

    def blocks(perturbation: str, levels: Sequence[float]) -> tuple[tuple[str, float], ...]:
        return tuple((perturbation, round(float(level), 12)) for level in levels)

    names = {"mass": "mass change", "action_noise": "action noise", "obs_noise": "obs. noise"}
    return [
        Metric("return", "return, unperturbed", True),
        # As H1 and H3 measure it: x0.2 stands for two losses and counts twice.
        *(
            Metric(f"kept_{p}_study", f"kept, {names[p]}, study levels (%)", True, blocks(p, lv))
            for p, lv in study.items()
        ),
        *(
            Metric(f"kept_{p}_paper", f"kept, {names[p]}, paper's levels (%)", True, blocks(p, lv))
            for p, lv in PAPER_GRIDS.items()
        ),
        Metric("bzip2_bytes", "bzip2 bytes per trajectory", False),
    ]


#: The measures of the final evaluation's actions (terl smoothness), lower is smoother for each;
#: its compression and periodicity measures are left out (bzip2 bytes are H2's, a period has no
#: better direction).
SMOOTHNESS = {
    "caps_smoothness": "CAPS smoothness, final evaluation",
    "mean_abs_delta": "mean abs. action change, final evaluation",
    "mean_abs_jerk": "mean abs. action jerk, final evaluation",
    "high_frequency_share": "high-frequency power share, final evaluation",
}


def trajectory_metrics() -> list[Metric]:
    """Bits per step under the family's shared predictor, then :data:`SMOOTHNESS`."""
    return [
        Metric("shared_bits", "bits per step, shared predictor, final evaluation", False),
        *(Metric(key, label, False) for key, label in SMOOTHNESS.items()),
    ]


def add_trajectory_values(
    values: dict[str, dict[int, dict[str, float]]],
    smoothness: Path,
    predictability: Sequence[Path],
) -> None:
    """Each run's mean smoothness over its episodes and its shared bits, into ``values``.

    Raises:
        ValueError: If a run has no seed, or is scored in two predictability CSVs (two
            families' predictors for one run).
    """
    for (_, method, run, seed), means in run_means(read_smoothness(smoothness)).items():
        if seed is None:
            raise ValueError(f"{smoothness}: run {run} has no seed")
        values[method].setdefault(seed, {}).update({key: means[key] for key in SMOOTHNESS})
    scored: dict[tuple[str, int], Path] = {}
    for path in predictability:
        for bits in read_predictability(path):
            if bits.seed is None:
                raise ValueError(f"{path}: run {bits.run} has no seed")
            if (bits.method, bits.seed) in scored:
                first = scored[(bits.method, bits.seed)]
                raise ValueError(f"{bits.method} seed {bits.seed} is scored in {first} and {path}")
            scored[(bits.method, bits.seed)] = path
            values[bits.method].setdefault(bits.seed, {})["shared_bits"] = bits.shared_bits


def per_seed_values(
    rows: Sequence[EpisodeResult], compression: Path, metrics: Sequence[Metric]
) -> dict[str, dict[int, dict[str, float]]]:
    """Arm -> seed -> metric key -> value, for every evaluated run.

    Raises:
        ValueError: If a run has no seed, lacks a level a metric needs or has other than 30
            episodes there, or its compression rows are not bzip2 at 1 decimal.
    """
    values: dict[str, dict[int, dict[str, float]]] = defaultdict(dict)
    for (method, seed), blocks in sorted(analyze.episode_returns(rows).items()):
        needed = {(BASELINE, 0.0)} | {b for m in metrics for b in m.blocks}
        problems = [
            f"{p} {level:g} ({len(blocks.get((p, level), []))} episodes)"
            for p, level in sorted(needed)
            if len(blocks.get((p, level), [])) != EPISODES
        ]
        if problems:
            raise ValueError(
                f"{method} seed {seed} has not {EPISODES} episodes at: " + ", ".join(problems)
            )
        base = float(np.mean(blocks[(BASELINE, 0.0)]))
        seed_values = {"return": base}
        for m in metrics:
            if m.blocks:
                kept = [100 * float(np.mean(blocks[b])) / base for b in m.blocks]
                seed_values[m.key] = float(np.mean(kept))
        values[method][seed] = seed_values
    for (method, seed), size in analyze.bzip2_bytes(compression).items():
        values[method].setdefault(seed, {})["bzip2_bytes"] = size
    return values


@dataclass(frozen=True)
class Comparison:
    method: str
    baseline: str
    metric: Metric
    n_method: int
    n_baseline: int
    difference: float
    half_width: float

    @property
    def verdict(self) -> str:
        primary = PRIMARY.get((self.method, self.baseline, self.metric.key))
        if primary:
            return f"primary: {primary}, judged in primary.md"
        if not math.isfinite(self.half_width):
            return "cannot be told (fewer than 2 seeds)"
        low, high = self.difference - self.half_width, self.difference + self.half_width
        if low > 0 or high < 0:
            return "better" if (low > 0) == self.metric.higher_is_better else "worse"
        return "cannot be told"


def _samples(values: Mapping[str, Mapping[int, Mapping[str, float]]], arm: str, key: str):
    return [v[key] for _, v in sorted(values.get(arm, {}).items()) if key in v]


def compare_pairs(
    values: Mapping[str, Mapping[int, Mapping[str, float]]], metrics: Sequence[Metric]
) -> list[Comparison]:
    """Every pair of :data:`PAIRS` whose arms both have the metric, on every metric."""
    comparisons = []
    for method, baseline in PAIRS:
        for m in metrics:
            a, b = _samples(values, method, m.key), _samples(values, baseline, m.key)
            if a and b:
                d, half = difference_ci(a, b, CONFIDENCE)
                comparisons.append(Comparison(method, baseline, m, len(a), len(b), d, half))
    return comparisons


def _number(value: float) -> str:
    if not math.isfinite(value):
        return "-"
    return f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}"


def markdown(
    values: Mapping[str, Mapping[int, Mapping[str, float]]], metrics: Sequence[Metric]
) -> str:
    arms = [a for a in ARMS if a in values] + sorted(set(values) - set(ARMS))
    lines = [
        "Exploratory: Welch 90% intervals, no correction for the many comparisons; none of",
        "these is a confirmation.",
        "",
        "Per arm, mean ± 90% interval over seeds (Student t):",
        "",
        "| metric | " + " | ".join(f"`{a}`" for a in arms) + " |",
        "| --- |" + " --- |" * len(arms),
    ]
    for m in metrics:
        cells = []
        for arm in arms:
            sample = _samples(values, arm, m.key)
            if sample:
                mean, half = mean_ci(sample, CONFIDENCE)
                cells.append(f"{_number(mean)} ± {_number(half)} (n={len(sample)})")
            else:
                cells.append("-")
        lines.append(f"| {m.label} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "The pairs, method minus baseline:",
        "",
        "| method | baseline | metric | n | difference [90% CI] | verdict |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for c in compare_pairs(values, metrics):
        low, high = c.difference - c.half_width, c.difference + c.half_width
        lines.append(
            f"| `{c.method}` | `{c.baseline}` | {c.metric.label} | {c.n_method}, {c.n_baseline} "
            f"| {_number(c.difference)} [{_number(low)}, {_number(high)}] | {c.verdict} |"
        )
    missing = [f"`{m}` - `{b}`" for m, b in PAIRS if m not in values or b not in values]
    if missing:
        lines += ["", "Not compared (an arm not evaluated): " + ", ".join(missing) + "."]
    lines += [
        "",
        "Every seed:",
        "",
        "| arm | seed | " + " | ".join(m.label for m in metrics) + " |",
        "| --- | --- |" + " --- |" * len(metrics),
    ]
    for arm in arms:
        for seed, seed_values in sorted(values[arm].items()):
            cells = [_number(seed_values.get(m.key, math.nan)) for m in metrics]
            lines.append(f"| `{arm}` | {seed} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_report(
    robustness: Path,
    compression: Path,
    levels_json: Path,
    folder: Path,
    smoothness: Path | None = None,
    predictability: Sequence[Path] = (),
) -> str:
    """exploratory.md and the two figures in ``folder``; returns the Markdown.

    Raises:
        ValueError: If the CSVs lack what a metric needs, or only one of ``smoothness`` and
            ``predictability`` is given.
    """
    if (smoothness is None) != (not predictability):
        raise ValueError("give both the smoothness CSV and the predictability CSVs, or neither")
    metrics = metrics_of(levels_json)
    rows = read_results(robustness)
    values = per_seed_values(rows, compression, metrics)
    if smoothness is not None:
        add_trajectory_values(values, smoothness, predictability)
        metrics += trajectory_metrics()
    text = markdown(values, metrics)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "exploratory.md").write_text(text)
    plot_robustness(rows, folder / "degradation")
    paper = {(p, round(level, 12)) for p, levels in PAPER_GRIDS.items() for level in levels}
    plot_robustness(
        [
            r
            for r in rows
            if r.perturbation == BASELINE or (r.perturbation, round(r.level, 12)) in paper
        ],
        folder / "paper_aggregate",
    )
    return text


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robustness", type=Path, required=True, help="terl evaluate's CSV")
    parser.add_argument("--compression", type=Path, required=True, help="terl compress's CSV")
    parser.add_argument("--levels", type=Path, required=True, help="levels.json of levels.py")
    parser.add_argument("-o", "--output", type=Path, required=True, help="the report's folder")
    parser.add_argument("--smoothness", type=Path, help="terl smoothness's CSV (exploratory)")
    parser.add_argument(
        "--predictability",
        type=Path,
        nargs="+",
        default=[],
        help="terl predictability's CSVs, one per family of arms sharing a predictor",
    )
    args = parser.parse_args(argv)
    given = [args.robustness, args.compression, args.levels, *args.predictability]
    for path in given + ([args.smoothness] if args.smoothness else []):
        if not path.is_file():
            parser.error(f"{path}: no such file")
    try:
        text = write_report(
            args.robustness,
            args.compression,
            args.levels,
            args.output,
            args.smoothness,
            args.predictability,
        )
    except ValueError as err:
        parser.error(str(err))
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
