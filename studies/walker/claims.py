"""The walker study's claims (issue 15): each TERL arm against its comparison, with 90% CIs.

Reads the reports that ``studies/walker/run.sh`` writes (``OUT/walker/report`` and
``OUT/walker-sb3/report``) and writes one Markdown file: each arm's metrics (mean ± 90% CI over
seeds), then, for each of the paper's claims, the differences that judge it with Welch's 90%
interval and the verdict of :mod:`terl_wrappers.analysis.comparison` (``better``/``worse``
when the whole interval lies on one side of zero, else ``cannot be told``). The pairs and the
rule were fixed before any run finished; nothing here depends on the numbers.

    python studies/walker/claims.py ~/terl-study -o ~/terl-study/claims.md
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from terl_wrappers.analysis import read_compression, read_results
from terl_wrappers.analysis.comparison import (
    METRICS,
    RunMetrics,
    compare,
    comparison_table,
    interval_text,
    run_metrics,
)
from terl_wrappers.analysis.predictability import read_predictability
from terl_wrappers.analysis.stats import mean_ci

SWEEPS = ("walker", "walker-sb3")
ARMS = ("sac", "sac_terl", "sac_terl_alpha0", "sac_terl_strong", "sb3_sac", "sb3_sac_terl")
#: TERL against SAC, in the scripts and through the wrapper (claims a-c).
AGAINST_SAC = (("sac_terl", "sac"), ("sac_terl_strong", "sac"), ("sb3_sac_terl", "sb3_sac"))
KEPT = ("kept_mass", "kept_action_noise", "kept_obs_noise")
CLAIMS: tuple[tuple[str, tuple[tuple[str, str], ...], tuple[str, ...]], ...] = (
    ("(a) TERL's return is at least SAC's", AGAINST_SAC, ("return",)),
    ("(b) TERL's trajectories compress better", AGAINST_SAC, ("compressed_bytes", "shared_bits")),
    ("(c) TERL loses less under each perturbation", AGAINST_SAC, KEPT),
    (
        "(d) the entropy term: TERL against its ablation (alpha 0)",
        (("sac_terl", "sac_terl_alpha0"), ("sac_terl_strong", "sac_terl_alpha0")),
        ("return", "compressed_bytes", "shared_bits", *KEPT),
    ),
    (
        "(d) the encoder: the ablation (alpha 0) against SAC",
        (("sac_terl_alpha0", "sac"),),
        ("return", "compressed_bytes", "shared_bits", *KEPT),
    ),
)


def read_study(out: Path) -> list[RunMetrics]:
    """Every run's metrics from both sweeps' reports (a sweep not reported yet is left out)."""
    runs: list[RunMetrics] = []
    for sweep in SWEEPS:
        report = out / sweep / "report"
        if not (report / "robustness.csv").is_file():
            continue
        compression = report / "compression.csv"
        predictability = report / "predictability.csv"
        runs += run_metrics(
            read_results(report / "robustness.csv"),
            read_compression(compression) if compression.is_file() else (),
            read_predictability(predictability) if predictability.is_file() else (),
        )
    return runs


def arms_table(runs: Sequence[RunMetrics]) -> str:
    """Each arm's metrics: mean ± 90% CI over its seeds."""
    lines = [
        "| arm | seeds | " + " | ".join(m.label for m in METRICS.values()) + " |",
        "| --- | --- |" + " --- |" * len(METRICS),
    ]
    for arm in ARMS:
        of = [r for r in runs if r.method == arm]
        if not of:
            continue
        cells = []
        for name in METRICS:
            values = [r.values[name] for r in of if name in r.values]
            if not values:
                cells.append("")
                continue
            cells.append(interval_text(*mean_ci(values)))
        lines.append(f"| `{arm}` | {len(of)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def claims_markdown(runs: Sequence[RunMetrics]) -> str:
    """The arms' table and one comparison table per claim (pairs with no runs are left out)."""
    parts = [
        "# The walker study: every comparison\n",
        "Mean ± 90% CI over seeds; each difference with Welch's 90% interval. Verdict: better or"
        " worse when the whole interval lies on one side of zero, else cannot be told.\n",
        "## Each arm\n",
        arms_table(runs),
    ]
    methods = {r.method for r in runs}
    for title, pairs, metrics in CLAIMS:
        comparisons = [
            compare(runs, method, baseline, metric)
            for method, baseline in pairs
            if {method, baseline} <= methods
            for metric in metrics
            if any(metric in r.values for r in runs if r.method == method)
            and any(metric in r.values for r in runs if r.method == baseline)
        ]
        if comparisons:
            parts += [f"## {title}\n", comparison_table(comparisons)]
    return "\n".join(parts)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path, help="the study's output folder (OUT)")
    parser.add_argument("-o", "--output", type=Path, help="Markdown file (default: print)")
    args = parser.parse_args(argv)
    runs = read_study(args.out)
    if not runs:
        parser.error(f"no report under {args.out}/walker/report or {args.out}/walker-sb3/report")
    text = claims_markdown(runs)
    if args.output is None:
        print(text, end="")
    else:
        args.output.write_text(text)
        print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
