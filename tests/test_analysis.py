"""Tests of the analysis tools: compression, robustness sweeps and aggregates, tables, plots."""

from __future__ import annotations

import csv
import io
import json
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.tensorboard import SummaryWriter

from terl_wrappers import cli
from terl_wrappers.analysis import (
    comparison,
    compression,
    plots,
    robustness,
    robustness_store,
    tables,
)
from terl_wrappers.analysis.compression import CompressionResult
from terl_wrappers.analysis.predictability import RunBits
from terl_wrappers.analysis.robustness import EpisodeResult
from terl_wrappers.analysis.runs import RunInfo, find_runs, task_label, task_name, torch_threads
from terl_wrappers.analysis.stats import average_ci, difference_ci, mean_ci
from terl_wrappers.rl import Policy, SquashedGaussianActor, save_policy

CHEETAH = "dm_control/cheetah-run-v0"

# (task, method) -> per-seed mean return, by perturbation level. Each run's two episodes are its
# mean -5 and +5. Chosen so that every aggregate below is a number worked out by hand.
RETURNS = {
    ("cheetah-run", "sac_terl"): {("none", 0.0): [800, 820], ("mass", 0.5): [400, 410]},
    ("cheetah-run", "sac"): {("none", 0.0): [700, 720], ("mass", 0.5): [350, 360]},
    ("walker-walk", "sac_terl"): {("none", 0.0): [900, 920], ("mass", 0.5): [450, 460]},
    ("walker-walk", "sac"): {("none", 0.0): [950, 970], ("mass", 0.5): [380, 390]},
}


def _results() -> list[EpisodeResult]:
    rows = []
    for (task, method), by_level in RETURNS.items():
        for (pert, level), means in by_level.items():
            for seed, mean in enumerate(means, start=1):
                for episode, delta in enumerate((-5.0, 5.0)):
                    rows.append(
                        EpisodeResult(
                            f"{task}__{method}__seed{seed}",
                            task,
                            method,
                            seed,
                            pert,
                            level,
                            episode,
                            mean + delta,
                            1000,
                        )
                    )
    return rows


@pytest.fixture
def results_csv(tmp_path: Path) -> Path:
    """A robustness CSV written with the csv module, as another tool would write it."""
    path = tmp_path / "robustness.csv"
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(robustness.COLUMNS)
        for r in _results():
            writer.writerow(
                [
                    r.run,
                    r.task,
                    r.method,
                    r.seed,
                    r.perturbation,
                    r.level,
                    r.episode,
                    r.episode_return,
                    r.length,
                ]
            )
    return path


def _compression_rows() -> list[CompressionResult]:
    sizes = {  # (task, method) -> per-seed compressed bytes (two episodes: -10 and +10)
        ("cheetah-run", "sac_terl"): [100, 120],
        ("cheetah-run", "sac"): [200, 220],
        ("walker-walk", "sac_terl"): [300, 300],
        ("walker-walk", "sac"): [250, 270],
    }
    rows = []
    for (task, method), values in sizes.items():
        for seed, size in enumerate(values, start=1):
            for episode, delta in enumerate((-10, 10)):
                rows.append(
                    CompressionResult(
                        f"{task}__{method}__seed{seed}",
                        task,
                        method,
                        seed,
                        episode,
                        1000,
                        48128,
                        size + delta,
                        "bzip2",
                        1,
                    )
                )
    return rows


def _save_tiny_policy(folder: Path, algorithm: str = "sac", seed: int = 1) -> Path:
    torch.manual_seed(seed)
    policy = Policy(SquashedGaussianActor(17, 6, hidden_dim=16)).eval()
    folder.mkdir(parents=True, exist_ok=True)
    return save_policy(folder / "model.pt", policy, algorithm=algorithm, env_id=CHEETAH)


# -------------------------------------------------------------------------------- statistics
def test_mean_ci_is_the_student_t_interval():
    mean, half = mean_ci([1.0, 2.0, 3.0, 4.0])
    assert mean == 2.5
    assert half == pytest.approx(2.3533634 * np.std([1, 2, 3, 4], ddof=1) / 2)  # t(0.95, 3)
    assert math.isnan(mean_ci([5.0])[1])
    with pytest.raises(ValueError, match="at least one"):
        mean_ci([])
    with pytest.raises(ValueError, match="confidence"):
        mean_ci([1.0, 2.0], confidence=1.5)


def test_average_ci_weighs_tasks_equally_and_ignores_the_spread_between_them():
    mean, half = average_ci([[0.0, 2.0], [10.0, 10.0, 10.0, 10.0]])
    assert mean == 5.5  # (1 + 10) / 2, not the pooled mean
    # Only the first group varies: sem = sqrt(2 / 2) / 2, dof = 1.
    assert half == pytest.approx(6.3137515 * 0.5)
    assert math.isnan(average_ci([[1.0], [2.0, 3.0]])[1])


def test_difference_ci_is_welchs_interval():
    from scipy import stats as scipy_stats

    a, b = [3.0, 4.5, 9.0], [1.0, 2.0, 3.1, 2.2]
    diff, half = difference_ci(a, b)
    welch = scipy_stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.9)
    assert diff == pytest.approx(np.mean(a) - np.mean(b))
    assert (diff - half, diff + half) == pytest.approx((welch.low, welch.high))
    assert difference_ci([1.0, 1.0], [0.0, 0.0]) == (1.0, 0.0)
    assert math.isnan(difference_ci([1.0], [2.0, 3.0])[1])
    with pytest.raises(ValueError, match="each sample"):
        difference_ci([], [1.0])


# --------------------------------------------------------------------------------- comparisons
def _episodes(run, method, seed, returns_by_level):
    return [
        EpisodeResult(run, "walker-walk", method, seed, pert, level, episode, value, 1000)
        for (pert, level), values in returns_by_level.items()
        for episode, value in enumerate(values)
    ]


def test_run_metrics_scores_each_run_against_its_own_baseline():
    rows = _episodes("a1", "a", 1, {("none", 0.0): [100.0, 300.0], ("mass", 0.5): [100.0]})
    rows += _episodes("a1", "a", 1, {("mass", 1.5): [50.0], ("obs_noise", 0.1): [150.0]})
    rows += _episodes("b1", "b", 1, {("none", 0.0): [0.0], ("mass", 0.5): [5.0]})
    packed = [
        CompressionResult("a1", "walker-walk", "a", 1, e, 1000, 9, n, "bzip2", 1)
        for e, n in enumerate((1000, 3000))
    ]
    bits = [RunBits("b1", "walker-walk", "b", 1, math.nan, -3.5, 900)]

    metrics = {m.run: m for m in comparison.run_metrics(rows, packed, bits)}

    # a1: baseline 200; mass levels 100 and 50 -> 37.5 %; observation noise 150 -> 75 %.
    assert metrics["a1"].values == {
        "return": 200.0,
        "kept_mass": 37.5,
        "kept_obs_noise": 75.0,
        "compressed_bytes": 2000.0,
    }
    # b1's baseline is 0: no percentage of it.
    assert metrics["b1"].values == {"return": 0.0, "shared_bits": -3.5}
    assert (metrics["b1"].method, metrics["b1"].seed) == ("b", 1)


def _runs(metric, a_values, b_values):
    return [
        comparison.RunMetrics(f"{m}{i}", "walker-walk", m, i, {metric: v})
        for m, values in (("a", a_values), ("b", b_values))
        for i, v in enumerate(values)
    ]


@pytest.mark.parametrize(
    ("metric", "a_values", "verdict"),
    [
        ("return", [10.0, 11.0, 12.0], "better"),
        ("return", [0.0, 1.0, 2.0], "worse"),
        ("return", [0.0, 6.0, 12.0], "cannot be told"),
        ("compressed_bytes", [0.0, 1.0, 2.0], "better"),  # fewer bytes is better
        ("shared_bits", [10.0, 11.0, 12.0], "worse"),
        ("return", [10.0], "cannot be told (fewer than 2 seeds)"),
    ],
)
def test_compare_judges_by_the_side_of_zero_the_interval_lies_on(metric, a_values, verdict):
    result = comparison.compare(_runs(metric, a_values, [5.0, 5.5, 6.0]), "a", "b", metric)
    assert result.difference == pytest.approx(np.mean(a_values) - 5.5)
    assert result.verdict == verdict
    table = comparison.comparison_table([result])
    assert "| `a` | `b` |" in table and table.rstrip().endswith(f"| {verdict} |")


def test_compare_refuses_what_it_cannot_compare():
    runs = _runs("return", [1.0, 2.0], [3.0, 4.0])
    with pytest.raises(ValueError, match="unknown metric 'speed'"):
        comparison.compare(runs, "a", "b", "speed")
    with pytest.raises(ValueError, match="no run of 'c'"):
        comparison.compare(runs, "c", "b", "return")
    with pytest.raises(ValueError, match="no run of 'a' on 'walker-walk' has the metric"):
        comparison.compare(runs, "a", "b", "compressed_bytes")
    other_task = [*runs, comparison.RunMetrics("x", "cheetah-run", "a", 1, {"return": 1.0})]
    with pytest.raises(ValueError, match="2 tasks"):
        comparison.compare(other_task, "a", "b", "return")
    assert comparison.compare(other_task, "a", "b", "return", task="walker-walk").difference == -2


def _evaluated(run, method, levels, episodes=2, base=100.0, kept=0.5):
    """Rows of one run: unperturbed at ``base``, each perturbed level at ``kept * base``."""
    blocks = {("none", 0.0): [base] * episodes}
    blocks.update({(pert, level): [kept * base] * episodes for pert, level in levels})
    return _episodes(run, method, int(run[-1]), blocks)


MASS_AND_NOISE = [("mass", 0.5), ("mass", 1.5), ("action_noise", 0.1), ("action_noise", 0.2)]


def test_compare_refuses_runs_evaluated_on_other_levels_and_can_use_the_shared_ones():
    rows = [
        *_evaluated("a1", "a", MASS_AND_NOISE, kept=0.8),
        *_evaluated("a2", "a", MASS_AND_NOISE, kept=0.9),
        *_evaluated("b1", "b", MASS_AND_NOISE, kept=0.5),
        # An interrupted evaluation: b2 lacks a mass level and an action-noise level, where it
        # would have kept little; its mean over what it has would look better than it is.
        *_evaluated("b2", "b", [("mass", 0.5), ("action_noise", 0.1)], kept=0.6),
    ]
    runs = comparison.run_metrics(rows)
    with pytest.raises(ValueError, match="not evaluated alike") as info:
        comparison.compare(runs, "a", "b", "kept_mass")
    message = str(info.value)
    assert "b2 lacks mass 1.5\n" in message and "--common-levels" in message
    with pytest.raises(ValueError, match=r"b2 lacks mass 1\.5; action_noise 0\.2"):
        comparison.check_evaluations(runs, "a", "b", ["kept_mass", "kept_action_noise"])
    assert comparison.compare(runs, "a", "b", "return").difference == 0  # no level missing

    common, note = comparison.restrict_to_common(rows, "a", "b")
    assert note == (
        "Compared on the levels and episodes all 4 runs of 'a' and 'b' on walker-walk have: "
        "unperturbed; mass 0.5; action_noise 0.1 (episodes 0, 1 of each). Left out: mass 1.5; "
        "action_noise 0.2."
    )
    result = comparison.compare(comparison.run_metrics(common), "a", "b", "kept_mass")
    assert result.method_values == (80.0, 90.0) and result.baseline_values == (50.0, 60.0)


def test_compare_refuses_runs_evaluated_with_other_episode_counts():
    rows = [*_evaluated("a1", "a", [("mass", 0.5)], episodes=3)]
    rows += _evaluated("a2", "a", [("mass", 0.5)], episodes=3)
    rows += _evaluated("b1", "b", [("mass", 0.5)], episodes=1)
    runs = comparison.run_metrics(rows)
    with pytest.raises(ValueError, match=r"episodes per level: 3 in a1, a2; 1 in b1\n"):
        comparison.compare(runs, "a", "b", "return")
    common, note = comparison.restrict_to_common(rows, "a", "b")
    assert "(episodes 0 of each). Left out: episodes 1, 2." in note
    assert {r.episode for r in common} == {0}
    assert comparison.compare(comparison.run_metrics(common), "a", "b", "return").difference == 0
    no_baseline = [r for r in rows if not (r.run == "b1" and r.perturbation == "none")]
    with pytest.raises(ValueError, match="share no unperturbed episodes"):
        comparison.restrict_to_common(no_baseline, "a", "b")


def test_run_metrics_says_why_a_run_lacks_a_metric():
    rows = _evaluated("b1", "b", [("mass", 0.5)], base=-10.0)
    bits = [RunBits("b1", "walker-walk", "b", 1, math.nan, math.nan, 900)]
    (metrics,) = comparison.run_metrics(rows, (), bits)
    assert metrics.values == {"return": -10.0}
    assert metrics.missing["kept_mass"] == "its unperturbed mean return (-10) is not positive"
    assert metrics.missing["shared_bits"].startswith(
        "its shared_bits in the predictability results is nan"
    )
    assert metrics.blocks == {("none", 0.0): frozenset({0, 1}), ("mass", 0.5): frozenset({0, 1})}


# -------------------------------------------------------------------------------- compression
def test_periodic_trajectories_compress_better_than_noise_with_every_compressor():
    t = np.arange(1000)
    periodic = np.stack([np.sin(2 * np.pi * t / 25 + k) for k in range(8)], axis=1)
    noise = np.random.default_rng(0).normal(size=(1000, 8))
    for algorithm in compression.available_algorithms():
        raw_p, periodic_size = compression.compressed_size(periodic, algorithm)
        raw_n, noise_size = compression.compressed_size(noise, algorithm)
        assert raw_p == raw_n == 128 + 1000 * 8 * 8  # the .npy header and float64 values
        assert periodic_size < 0.5 * noise_size, algorithm


def test_npy_bytes_round_to_one_decimal_before_saving():
    a = np.array([[0.12, 0.96], [1.04, -0.31]], dtype=np.float32)
    b = np.array([[0.09, 1.01], [0.99, -0.33]])
    assert compression.npy_bytes(a) == compression.npy_bytes(b)
    loaded = np.load(io.BytesIO(compression.npy_bytes(a)))
    assert loaded.dtype == np.float64
    assert np.array_equal(loaded, [[0.1, 1.0], [1.0, -0.3]])
    assert compression.npy_bytes(a, decimals=2) != compression.npy_bytes(b, decimals=2)
    with pytest.raises(ValueError, match="unknown algorithm"):
        compression.compressed_size(a, "zip")


def test_split_episodes_cuts_concatenated_evaluations():
    states, actions = np.arange(10.0).reshape(5, 2), -np.arange(5.0).reshape(5, 1)
    parts = compression.split_episodes(states, actions, np.array([2, 3]))
    assert [p.shape for p in parts] == [(2, 3), (3, 3)]
    assert np.array_equal(parts[1][0], [4.0, 5.0, -2.0])
    with pytest.raises(ValueError, match="sum to 4"):
        compression.split_episodes(states, actions, np.array([2, 2]))


def test_sizes_are_normalized_by_the_largest_method_of_each_task():
    sizes = {
        (s.task, s.method, s.seed): s for s in compression.normalized_sizes(_compression_rows())
    }
    # cheetah: largest method mean = sac's 210; walker: terl's 300.
    assert sizes[("cheetah-run", "sac_terl", 1)].normalized == pytest.approx(100 / 210)
    assert sizes[("cheetah-run", "sac", 2)].normalized == pytest.approx(220 / 210)
    assert sizes[("walker-walk", "sac_terl", 1)].normalized == pytest.approx(1.0)
    assert sizes[("walker-walk", "sac", 1)].normalized == pytest.approx(250 / 300)
    assert sizes[("walker-walk", "sac", 1)].compressed_bytes == 250.0
    summary = compression.summarize_compression(_compression_rows())
    assert summary["cheetah-run"]["sac_terl"][0] == pytest.approx(110 / 210)
    assert summary["all"]["sac_terl"][0] == pytest.approx((110 / 210 + 1.0) / 2)
    mixed = [
        *_compression_rows(),
        CompressionResult("x", "cheetah-run", "sac", 3, 0, 9, 9, 9, "zlib", 1),
    ]
    with pytest.raises(ValueError, match="mix"):
        compression.normalized_sizes(mixed)


def test_measure_compressibility_reads_run_folders(tmp_path):
    t = np.arange(200)
    for method, actions in (
        ("sac_terl", np.stack([np.sin(t / 4.0)] * 6, axis=1)),
        ("sac", np.random.default_rng(1).uniform(-1, 1, size=(200, 6))),
    ):
        folder = tmp_path / "runs" / f"cheetah-run__{method}__seed1"
        folder.mkdir(parents=True)
        states = np.stack([np.cos(t / 4.0)] * 17, axis=1)
        np.savez(
            folder / "eval_trajectories.npz",
            states=states,
            actions=actions,
            lengths=np.array([100, 100]),
            rewards=np.zeros(200),
            returns=np.zeros(2),
        )
        (folder / "summary.json").write_text(
            json.dumps({"algorithm": method, "env_id": CHEETAH, "seed": 1})
        )
    path = compression.measure_compressibility(tmp_path / "runs", tmp_path / "c.csv")
    rows = compression.read_compression(path)
    assert len(rows) == 4 and {r.length for r in rows} == {100}
    size = {(r.method, r.episode): r.compressed_bytes for r in rows}
    assert size[("sac_terl", 0)] < size[("sac", 0)] and size[("sac_terl", 1)] < size[("sac", 1)]
    assert {r.raw_bytes for r in rows} == {128 + 100 * 23 * 8}
    with pytest.raises(FileNotFoundError, match="expected a run folder"):
        compression.measure_compressibility(tmp_path / "c.csv", tmp_path / "d.csv")
    with pytest.raises(FileNotFoundError, match="no run folder"):
        compression.measure_compressibility(
            tmp_path / "runs", tmp_path / "d.csv", rollout_episodes=1
        )


def test_measure_compressibility_rolls_a_policy_out(tmp_path):
    _save_tiny_policy(tmp_path / "cheetah-run__sac__seed1")
    path = compression.measure_compressibility(
        tmp_path, tmp_path / "c.csv", rollout_episodes=2, max_episode_steps=15, algorithm="zlib"
    )
    rows = compression.read_compression(path)
    assert [(r.episode, r.length, r.algorithm) for r in rows] == [(0, 15, "zlib"), (1, 15, "zlib")]
    assert rows[0].run == "cheetah-run__sac__seed1" and rows[0].seed == 1


# ----------------------------------------------------------------------------------- run names
def test_run_names_and_labels(tmp_path):
    assert task_name("dm_control/quadruped-walk-v0") == "quadruped-walk"
    assert task_label("quadruped-walk") == "Quadruped Walk"
    folder = tmp_path / "walker-walk__sac_rpc__seed4"
    folder.mkdir()
    (folder / "events.out.tfevents.1.host").write_bytes(b"")
    (run,) = find_runs(tmp_path, needs="events")
    assert (run.task, run.method, run.seed, run.run) == ("walker-walk", "sac_rpc", 4, folder.name)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        find_runs(tmp_path / "missing", needs="model.pt")
    other = tmp_path / "elsewhere" / folder.name
    other.mkdir(parents=True)
    (other / "events.out.tfevents.2.host").write_bytes(b"")
    with pytest.raises(ValueError, match="unique"):
        find_runs([folder, other], needs="events")


def _trajectories(folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(
        folder / "eval_trajectories.npz",
        states=np.zeros((5, 17)),
        actions=np.zeros((5, 6)),
        lengths=np.array([5]),
    )


def test_a_folder_holding_a_run_file_and_run_folders_gives_all_of_them(tmp_path):
    runs = tmp_path / "runs"
    # --run-name . wrote a run into runs/ itself, beside two run folders.
    for folder in (runs, runs / "cheetah-run__sac__seed1", runs / "cheetah-run__sac__seed2"):
        _trajectories(folder)
        _save_tiny_policy(folder)
    with pytest.warns(UserWarning, match=r"runs holds a model\.pt of its own and 2 run folder"):
        found = find_runs(runs, needs="model.pt")
    assert [r.run for r in found] == ["runs", "cheetah-run__sac__seed1", "cheetah-run__sac__seed2"]
    with pytest.warns(UserWarning, match="analysing all 3"):
        path = compression.measure_compressibility(runs, tmp_path / "c.csv")
    assert len({r.run for r in compression.read_compression(path)}) == 3  # was 1 of 3
    # A run folder alone is one run, without a warning.
    (run,) = find_runs(runs / "cheetah-run__sac__seed1", needs="model.pt")
    assert run.run == "cheetah-run__sac__seed1"


def test_a_stray_file_that_is_no_run_beside_run_folders_is_refused_clearly(tmp_path):
    runs = tmp_path / "runs"
    _save_tiny_policy(runs / "cheetah-run__sac__seed1")
    torch.save(torch.zeros(3), runs / "model.pt")  # a stray file: no run's metadata
    with pytest.raises(
        ValueError, match=r"holds a model\.pt of its own beside 1 run folder"
    ) as info:
        find_runs(runs, needs="model.pt")
    assert f"Move the stray file out of {runs}" in str(info.value)


@pytest.mark.parametrize("content", ["{not json", "[1, 2]", ""])
def test_a_corrupt_summary_is_named_in_the_error(tmp_path, content):
    folder = tmp_path / "walker-walk__sac__seed1"
    folder.mkdir()
    (folder / "events.out.tfevents.1.host").write_bytes(b"")
    (folder / "summary.json").write_text(content)
    with pytest.raises(ValueError, match=r"walker-walk__sac__seed1/summary\.json is not a run"):
        find_runs(tmp_path, needs="events")


# ------------------------------------------------------------------------ robustness aggregation
def test_results_round_trip_and_perturbation_grids(results_csv):
    rows = robustness.read_results(results_csv)
    assert rows == _results()
    assert robustness.PAPER_GRIDS == {
        "mass": (0.5, 0.75, 1.25, 1.5),
        "action_noise": (0.05, 0.1, 0.15, 0.2, 0.25, 0.3),
        "obs_noise": (0.02, 0.04, 0.06, 0.08, 0.1),
    }
    assert robustness.resolve_perturbations(["mass"]) == {"mass": (0.5, 0.75, 1.25, 1.5)}
    with pytest.raises(ValueError, match="unknown perturbation"):
        robustness.resolve_perturbations(["gravity"])
    with pytest.raises(ValueError, match="> 0"):
        robustness.resolve_perturbations({"mass": [0.0]})
    with pytest.raises(ValueError, match=">= 0"):
        robustness.resolve_perturbations({"obs_noise": [-0.1]})


def test_normalized_curves_follow_the_paper(results_csv):
    curves = robustness.normalized_curves(robustness.read_results(results_csv))
    assert set(curves) == {"mass"}
    terl = {p.level: p for p in curves["mass"]["sac_terl"]}
    sac = {p.level: p for p in curves["mass"]["sac"]}
    # normalizers: cheetah 810 (TERL), walker 960 (SAC); identity point = the baseline.
    assert terl[1.0].mean == pytest.approx((810 / 810 + 910 / 960) / 2)
    assert terl[0.5].mean == pytest.approx((405 / 810 + 455 / 960) / 2)
    assert sac[0.5].mean == pytest.approx((355 / 810 + 385 / 960) / 2)
    assert terl[0.5].tasks == 2 and terl[0.5].ci > 0


def test_performance_kept_averages_per_task_ratios(results_csv):
    rows = robustness.read_results(results_csv)
    kept = robustness.performance_kept(rows)["mass"]
    assert kept["sac_terl"][0.5] == pytest.approx(50.0)
    assert kept["sac"][0.5] == pytest.approx(100 * (355 / 710 + 385 / 960) / 2)
    pooled = robustness.performance_kept(rows, pooled=True)["mass"]
    assert pooled["sac"][0.5] == pytest.approx(100 * (355 + 385) / (710 + 960))


def test_normalizing_needs_the_baseline(results_csv):
    rows = [r for r in robustness.read_results(results_csv) if r.perturbation != "none"]
    with pytest.raises(ValueError, match="no unperturbed rows"):
        robustness.normalized_curves(rows)


# --------------------------------------------------------------------------------------- tables
def test_tables_from_results(results_csv, tmp_path):
    rows = robustness.read_results(results_csv)
    scores = tables.scores_table(tables.scores_from_robustness(rows))
    assert "| Task | TERL | SAC |" in scores
    assert "| Cheetah Run | **810 ± 63** | 710 ± 63 |" in scores
    assert "| Walker Walk | 910 ± 63 | **960 ± 63** |" in scores
    assert "Student t" in scores
    kept = tables.performance_kept_table(rows, "mass")
    assert "| s=0.50 | **50.0** | 45.1 |" in kept
    with pytest.raises(ValueError, match="no 'obs_noise' rows"):
        tables.performance_kept_table(rows, "obs_noise")
    comp = tables.compression_table(_compression_rows())
    assert "| All tasks | **0.76 ±" in comp and "(110 B)" in comp

    run = tmp_path / "runs" / "cheetah-run__sac__seed1"
    run.mkdir(parents=True)
    (run / "summary.json").write_text(
        json.dumps({"algorithm": "sac", "env_id": CHEETAH, "seed": 1, "eval_return_mean": 512.0})
    )
    comp_csv = tmp_path / "compression.csv"
    comp_csv.write_text(
        ",".join(compression.COLUMNS)
        + "\n"
        + "".join(",".join(r.to_row()) + "\n" for r in _compression_rows())
    )
    path = tables.write_tables(
        tmp_path / "out" / "tables.md",
        robustness=results_csv,
        runs=tmp_path / "runs",
        compression=comp_csv,
    )
    text = path.read_text()
    assert "## Scores (final evaluation return)" in text and "| Cheetah Run | 512 |" in text
    assert "## Performance kept under mass change" in text
    assert "## Trajectory compressibility" in text
    with pytest.raises(ValueError, match="at least one"):
        tables.write_tables(tmp_path / "t.md")


# ---------------------------------------------------------------------------------------- plots
def _is_png(path: Path) -> bool:
    return path.stat().st_size > 1000 and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _is_svg(path: Path) -> bool:
    return path.stat().st_size > 1000 and "<svg" in path.read_text()[:1000]


def _fake_logs(root: Path) -> None:
    for task, scale in (("cheetah-run", 800.0), ("walker-walk", 900.0)):
        for method, factor in (("sac_terl", 1.0), ("sac", 0.8)):
            for seed in (1, 2):
                writer = SummaryWriter(str(root / f"{task}__{method}__seed{seed}"))
                steps = range(0, 5001, 1000) if seed == 1 else range(0, 5001, 500)
                for step in steps:
                    writer.add_scalar("eval/return", scale * factor * step / 5000 + seed, step)
                writer.close()


def test_learning_curves_average_seeds_on_a_common_grid(tmp_path):
    _fake_logs(tmp_path)
    curves = plots.learning_curves(find_runs(tmp_path, needs="events"))
    steps, mean, ci, n = curves["cheetah-run"]["sac"]
    assert n == 2 and steps[0] == 0 and steps[-1] == 5000 and len(steps) == 11
    # Both seeds are linear in the step: the mean is the line with offset 1.5.
    assert np.allclose(mean, 640.0 * steps / 5000 + 1.5)
    assert np.allclose(ci, 6.3137515 * 0.5)  # seeds differ by 1: sem 0.5, t(0.95, 1)
    paths = plots.plot_learning_curves(tmp_path, tmp_path / "fig" / "learning.png")
    assert [p.name for p in paths] == ["learning.png", "learning.svg"]
    assert _is_png(paths[0]) and _is_svg(paths[1])
    with pytest.raises(ValueError, match="no run has the scalar"):
        plots.plot_learning_curves(tmp_path, tmp_path / "x", tag="eval/missing")
    writer = SummaryWriter(str(tmp_path / "cheetah-run__sac__seed3"))
    writer.add_scalar("charts/SPS", 100.0, 1)
    writer.close()
    with pytest.warns(UserWarning, match=r"1 run\(s\) without the scalar 'eval/return'"):
        curves = plots.learning_curves(find_runs(tmp_path, needs="events"))
    assert curves["cheetah-run"]["sac"][3] == 2


def test_robustness_and_compression_figures(results_csv, tmp_path):
    paths = plots.plot_robustness(results_csv, tmp_path / "robustness")
    assert _is_png(paths[0]) and _is_svg(paths[1])
    paths = plots.plot_compression(_compression_rows(), tmp_path / "compression", formats=["png"])
    assert len(paths) == 1 and _is_png(paths[0])


def test_a_figure_of_the_same_data_is_the_same_file(results_csv, tmp_path):
    # No save date and no random element ids: a regenerated figure changes with its data only.
    first = plots.plot_robustness(results_csv, tmp_path / "a", formats=["svg", "pdf", "png"])
    again = plots.plot_robustness(results_csv, tmp_path / "b", formats=["svg", "pdf", "png"])
    for a, b in zip(first, again, strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name


def test_action_trajectory_figure(tmp_path):
    t = np.arange(60)
    for method in ("sac_terl", "sac"):
        folder = tmp_path / f"cheetah-run__{method}__seed1"
        folder.mkdir()
        np.savez(
            folder / "eval_trajectories.npz",
            states=np.zeros((60, 17)),
            actions=np.sin(np.outer(t, np.arange(1, 7)) / 9),
            lengths=np.array([30, 30]),
        )
        (folder / "summary.json").write_text(
            json.dumps({"algorithm": method, "env_id": CHEETAH, "seed": 1})
        )
    paths = plots.plot_action_trajectories(tmp_path, tmp_path / "actions", dims=[0, 5], steps=25)
    assert _is_png(paths[0]) and _is_svg(paths[1])
    with pytest.raises(ValueError, match="dims"):
        plots.plot_action_trajectories(tmp_path, tmp_path / "actions", dims=[6])
    with pytest.raises(ValueError, match="episode 2 out of range"):
        plots.plot_action_trajectories(tmp_path, tmp_path / "actions", episode=2)


# ----------------------------------------------------------------------- real robustness sweeps
GRID = {"mass": [0.5], "action_noise": [0.2], "obs_noise": [0.05]}


def test_evaluate_robustness_on_a_real_policy_and_resume(tmp_path, monkeypatch):
    _save_tiny_policy(tmp_path / "runs" / "cheetah-run__sac__seed3", seed=3)
    out = tmp_path / "results" / "robustness.csv"
    path = robustness.evaluate_robustness(
        tmp_path / "runs", GRID, episodes=2, output=out, max_episode_steps=10, progress=False
    )
    assert path == out
    header = out.read_text().splitlines()[0]
    assert header == "run,task,method,seed,perturbation,level,episode,return,length"
    rows = robustness.read_results(out)
    blocks = [(r.perturbation, r.level, r.episode) for r in rows]
    assert blocks == [
        ("none", 0.0, 0),
        ("none", 0.0, 1),
        ("mass", 0.5, 0),
        ("mass", 0.5, 1),
        ("action_noise", 0.2, 0),
        ("action_noise", 0.2, 1),
        ("obs_noise", 0.05, 0),
        ("obs_noise", 0.05, 1),
    ]
    assert {(r.run, r.task, r.method, r.seed, r.length) for r in rows} == {
        ("cheetah-run__sac__seed3", "cheetah-run", "sac", 3, 10)
    }
    returns = {(r.perturbation, r.episode): r.episode_return for r in rows}
    assert all(math.isfinite(v) for v in returns.values())
    assert returns[("mass", 0)] != returns[("none", 0)]
    assert returns[("obs_noise", 0)] != returns[("none", 0)]

    # Interrupted in the last block: one of its rows lost, a torn line left behind.
    lines = out.read_text().splitlines(keepends=True)
    out.write_text("".join(lines[:-1]) + "cheetah-run__sac__seed3,cheetah-run,sa")
    with pytest.warns(UserWarning, match="incomplete last line"):
        assert robustness.read_results(out) == rows[:-1]
    calls = []
    original = robustness.evaluate

    def counting(*args, **kwargs):
        calls.append(kwargs["seed"])
        return original(*args, **kwargs)

    monkeypatch.setattr(robustness, "evaluate", counting)
    robustness.evaluate_robustness(
        tmp_path / "runs", GRID, episodes=2, output=out, max_episode_steps=10, progress=False
    )
    assert calls == [0, 1]  # only the obs-noise block again
    assert robustness.read_results(out) == rows  # reproducible: the same numbers again

    calls.clear()
    robustness.evaluate_robustness(
        tmp_path / "runs", GRID, episodes=2, output=out, max_episode_steps=10, progress=False
    )
    assert calls == []

    # More episodes for one perturbation: that block and the baseline are redone, others kept.
    robustness.evaluate_robustness(
        tmp_path / "runs",
        {"mass": [0.5]},
        episodes=3,
        output=out,
        max_episode_steps=10,
        progress=False,
    )
    assert calls == [0, 1, 2, 0, 1, 2]
    counts = {}
    for r in robustness.read_results(out):
        counts[r.perturbation] = counts.get(r.perturbation, 0) + 1
    assert counts == {"none": 3, "mass": 3, "action_noise": 2, "obs_noise": 2}


def test_evaluate_robustness_refuses_a_csv_of_other_settings(tmp_path, monkeypatch):
    _save_tiny_policy(tmp_path / "runs" / "cheetah-run__sac__seed1")
    out = tmp_path / "robustness.csv"
    grid = {"mass": [0.5]}
    common = {"episodes": 1, "output": out, "progress": False}
    robustness.evaluate_robustness(tmp_path / "runs", grid, max_episode_steps=5, **common)
    text = out.read_text()
    record = json.loads(robustness.settings_path(out).read_text())
    assert record["settings"] == {
        "seed": 0,
        "max_episode_steps": 5,
        "env_id": None,
        "deterministic": True,
    }
    calls = []
    original = robustness.evaluate

    def counting(*args, **kwargs):
        calls.append(kwargs["seed"])
        return original(*args, **kwargs)

    monkeypatch.setattr(robustness, "evaluate", counting)
    # Each of these changes the numbers; the blocks were reused before, evaluating nothing.
    for change, said in (
        ({"max_episode_steps": 6}, "max_episode_steps 5 (now 6)"),
        ({"max_episode_steps": 5, "seed": 1}, "seed 0 (now 1)"),
        ({"max_episode_steps": 5, "deterministic": False}, "deterministic True (now False)"),
        (
            {"max_episode_steps": 5, "env_id": "dm_control/walker-walk-v0"},
            "env_id None (now 'dm_control/walker-walk-v0')",
        ),
    ):
        with pytest.raises(ValueError, match="other settings: " + re.escape(said)):
            robustness.evaluate_robustness(tmp_path / "runs", grid, **change, **common)
        assert out.read_text() == text and calls == []
    robustness.evaluate_robustness(tmp_path / "runs", grid, max_episode_steps=5, **common)
    assert calls == [] and out.read_text() == text  # the same settings: resumed, nothing to do

    # Another CSV is no trouble; a CSV without its record (an older terl's) is refused.
    robustness.evaluate_robustness(
        tmp_path / "runs", grid, max_episode_steps=6, **{**common, "output": tmp_path / "other.csv"}
    )
    assert calls == [0, 0]
    robustness.settings_path(out).unlink()
    with pytest.raises(ValueError, match="not the record of the settings"):
        robustness.evaluate_robustness(tmp_path / "runs", grid, max_episode_steps=5, **common)


def test_evaluate_robustness_evaluates_a_run_trained_again(tmp_path):
    folder = tmp_path / "runs" / "cheetah-run__sac__seed1"
    _save_tiny_policy(folder, seed=1)
    out = tmp_path / "robustness.csv"
    kwargs = {"episodes": 1, "output": out, "max_episode_steps": 5, "progress": False}
    robustness.evaluate_robustness(tmp_path / "runs", {"mass": [0.5]}, **kwargs)
    old = robustness.read_results(out)
    _save_tiny_policy(folder, seed=2)  # the run trained again: another model.pt
    with pytest.warns(UserWarning, match="policy file of cheetah-run__sac__seed1 changed"):
        robustness.evaluate_robustness(tmp_path / "runs", {"mass": [0.5]}, **kwargs)
    new = robustness.read_results(out)
    fresh = tmp_path / "fresh.csv"
    robustness.evaluate_robustness(
        tmp_path / "runs", {"mass": [0.5]}, **{**kwargs, "output": fresh}
    )
    assert new == robustness.read_results(fresh) and new != old


def test_evaluating_in_parallel_gives_the_serial_rows_and_resumes(tmp_path, capsys):
    for seed in (1, 2):
        _save_tiny_policy(tmp_path / "runs" / f"cheetah-run__sac__seed{seed}", seed=seed)
    grid = {"mass": [0.5, 1.5], "action_noise": [0.2], "obs_noise": [0.05]}
    kwargs = {"episodes": 2, "max_episode_steps": 10, "progress": False}
    serial = tmp_path / "serial.csv"
    robustness.evaluate_robustness(tmp_path / "runs", grid, output=serial, **kwargs)
    # Half done before (the mass blocks), the rest by two worker processes through the CLI.
    parallel = tmp_path / "parallel.csv"
    robustness.evaluate_robustness(
        tmp_path / "runs", {"mass": [0.5, 1.5]}, output=parallel, **kwargs
    )
    flags = ["--max-episode-steps", "10", "--episodes", "2", "--no-progress", "-o", str(parallel)]
    levels = ["--mass-scales", "0.5", "1.5", "--action-sigmas", "0.2", "--obs-sigmas", "0.05"]
    assert cli.main(["evaluate", str(tmp_path / "runs"), *flags, *levels, "--jobs", "2"]) == 0
    assert "20 episodes of 2 runs" in capsys.readouterr().out

    def by_block(path):
        rows = robustness.read_results(path)
        return sorted(rows, key=lambda r: (r.run, r.perturbation, r.level, r.episode))

    assert len(by_block(serial)) == 2 * 5 * 2
    assert by_block(parallel) == by_block(serial)
    with pytest.raises(ValueError, match="jobs must be a positive int, got 0"):
        robustness.evaluate_robustness(tmp_path / "runs", grid, output=serial, jobs=0, **kwargs)


def test_an_interrupted_evaluation_says_how_to_go_on(tmp_path, monkeypatch, capsys):
    _save_tiny_policy(tmp_path / "runs" / "cheetah-run__sac__seed1")

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(robustness, "evaluate_robustness", interrupted)
    out = tmp_path / "robustness.csv"
    assert cli.main(["evaluate", str(tmp_path / "runs"), "-o", str(out)]) == 130
    said = capsys.readouterr().err
    assert f"interrupted; the finished blocks are in {out}: run the same command again" in said


def test_one_evaluation_writes_a_csv_at_a_time_and_repeated_rows_are_kept_once(
    tmp_path, monkeypatch, capsys
):
    _save_tiny_policy(tmp_path / "runs" / "cheetah-run__sac__seed1")
    out = tmp_path / "robustness.csv"
    flags = ["--max-episode-steps", "5", "--episodes", "2", "--mass-scales", "0.5"]
    command = ["evaluate", str(tmp_path / "runs"), "--perturbations", "mass", *flags]
    with robustness_store.evaluation_lock(out):  # another evaluation, as far as flock can tell
        assert cli.main([*command, "--no-progress", "-o", str(out)]) == 2
    said = capsys.readouterr().err
    assert f"another evaluation is writing {out} (it holds {out}.lock)" in said
    assert not out.exists()
    assert cli.main([*command, "--no-progress", "-o", str(out)]) == 0
    rows = robustness.read_results(out)
    assert len(rows) == 4

    # Two evaluations at once before the lock: the mass block appended twice, the same numbers.
    lines = out.read_text().splitlines(keepends=True)
    out.write_text("".join(lines + lines[3:]))
    calls = []
    monkeypatch.setattr(robustness, "evaluate", lambda *a, **k: calls.append(1))
    kwargs = {"episodes": 2, "output": out, "max_episode_steps": 5, "progress": False}
    with pytest.warns(UserWarning, match="2 episode rows were written twice"):
        robustness.evaluate_robustness(tmp_path / "runs", {"mass": [0.5]}, **kwargs)
    assert calls == [] and robustness.read_results(out) == rows
    out.write_text("".join([*lines, lines[-1].replace(",5\n", ",6\n")]))  # another length
    with pytest.raises(
        ValueError,
        match=r"episode 1 of cheetah-run__sac__seed1 mass 0\.5 is written twice with different",
    ):
        robustness.evaluate_robustness(tmp_path / "runs", {"mass": [0.5]}, **kwargs)


def test_a_killed_evaluation_stops_its_workers_and_keeps_its_finished_blocks(tmp_path):
    _save_tiny_policy(tmp_path / "runs" / "cheetah-run__sac__seed1")
    out = tmp_path / "robustness.csv"
    levels = [str(0.5 + i / 10) for i in range(20)]
    command = [sys.executable, "-m", "terl_wrappers.cli", "evaluate", str(tmp_path / "runs")]
    command += ["--perturbations", "mass", "--mass-scales", *levels, "--episodes", "2"]
    command += ["--max-episode-steps", "500", "--jobs", "2", "--no-progress", "-o", str(out)]
    process = subprocess.Popen(command, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out.exists() and len(out.read_text().splitlines()) > 1):
        assert process.poll() is None and time.monotonic() < deadline, process.stderr.read()
        time.sleep(0.2)
    process.terminate()  # SIGTERM, as kill sends it
    _, said = process.communicate(timeout=60)
    assert process.returncode == 128 + signal.SIGTERM, said
    assert f"stopped (SIGTERM); the finished blocks are in {out}: run the same command" in said
    rows = robustness.read_results(out)
    blocks = {(r.perturbation, r.level) for r in rows}
    assert 0 < len(blocks) < 21 and len(rows) == 2 * len(blocks)  # whole blocks only


def test_evaluate_robustness_skips_a_run_whose_policy_cannot_be_read(tmp_path):
    _save_tiny_policy(tmp_path / "runs" / "cheetah-run__sac__seed1")
    bad = _save_tiny_policy(tmp_path / "runs" / "cheetah-run__sac__seed2")
    bad.write_bytes(bad.read_bytes()[:100])  # truncated
    out = tmp_path / "robustness.csv"
    kwargs = {"episodes": 1, "output": out, "max_episode_steps": 5, "progress": False}
    with pytest.raises(ValueError, match=f"policy file {bad} cannot be read: it is truncated"):
        robustness.evaluate_robustness(tmp_path / "runs", {"mass": [0.5]}, **kwargs)
    skipped = []
    robustness.evaluate_robustness(
        tmp_path / "runs",
        {"mass": [0.5]},
        on_bad_run=lambda run, err: skipped.append((run.run, str(err))),
        **kwargs,
    )
    assert [name for name, _ in skipped] == ["cheetah-run__sac__seed2"]
    assert "weights_only" not in skipped[0][1] and str(bad) in skipped[0][1]
    rows = robustness.read_results(out)
    assert {r.run for r in rows} == {"cheetah-run__sac__seed1"} and len(rows) == 2


def test_measure_compressibility_skips_a_run_whose_files_cannot_be_read(tmp_path):
    _save_tiny_policy(tmp_path / "runs" / "cheetah-run__sac__seed1")
    bad = _save_tiny_policy(tmp_path / "runs" / "cheetah-run__sac__seed2")
    bad.write_bytes(b"")
    skipped = []
    path = compression.measure_compressibility(
        tmp_path / "runs",
        tmp_path / "c.csv",
        rollout_episodes=1,
        max_episode_steps=5,
        on_bad_run=lambda run, err: skipped.append((run.run, str(err))),
    )
    assert skipped == [
        ("cheetah-run__sac__seed2", f"policy file {bad} cannot be read: it is empty (0 bytes)")
    ]
    assert {r.run for r in compression.read_compression(path)} == {"cheetah-run__sac__seed1"}
    with pytest.raises(ValueError, match="it is empty"):
        compression.measure_compressibility(
            tmp_path / "runs", tmp_path / "d.csv", rollout_episodes=1, max_episode_steps=5
        )

    # The runs' final evaluation episodes: one archive truncated.
    for seed in (1, 2):
        folder = tmp_path / "runs" / f"cheetah-run__sac__seed{seed}"
        np.savez(
            folder / "eval_trajectories.npz",
            states=np.zeros((5, 17)),
            actions=np.zeros((5, 6)),
            lengths=np.array([5]),
        )
    npz = tmp_path / "runs" / "cheetah-run__sac__seed1" / "eval_trajectories.npz"
    npz.write_bytes(npz.read_bytes()[:50])
    skipped.clear()
    path = compression.measure_compressibility(
        tmp_path / "runs",
        tmp_path / "e.csv",
        on_bad_run=lambda run, err: skipped.append((run.run, str(err))),
    )
    assert [name for name, _ in skipped] == ["cheetah-run__sac__seed1"]
    assert f"evaluation trajectories {npz} cannot be read" in skipped[0][1]
    assert {r.run for r in compression.read_compression(path)} == {"cheetah-run__sac__seed2"}


def test_evaluate_robustness_rejects_bad_inputs(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        robustness.evaluate_robustness(tmp_path / "nothing", GRID, output=tmp_path / "r.csv")
    with pytest.raises(FileNotFoundError, match=r"no run folder with model\.pt"):
        robustness.evaluate_robustness(tmp_path, GRID, output=tmp_path / "r.csv")
    _save_tiny_policy(tmp_path / "a" / "cheetah-run__sac__seed1")
    with pytest.raises(ValueError, match="episodes"):
        robustness.evaluate_robustness(tmp_path / "a", GRID, episodes=0)
    other = tmp_path / "other.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="not a robustness CSV"):
        robustness.evaluate_robustness(tmp_path / "a", GRID, episodes=1, output=other)


def test_evaluating_on_a_task_of_other_sizes_is_refused_with_the_sizes(tmp_path):
    policy = _save_tiny_policy(tmp_path / "runs" / "cheetah-run__sac__seed1")
    with pytest.raises(ValueError, match="does not fit dm_control/walker-walk-v0") as info:
        robustness.evaluate_robustness(
            tmp_path / "runs",
            {"mass": [0.5]},
            episodes=1,
            output=tmp_path / "r.csv",
            env_id="dm_control/walker-walk-v0",
            progress=False,
        )
    assert str(info.value).startswith(f"policy file {policy} (trained on {CHEETAH})")
    assert "observations of 17 numbers, dm_control/walker-walk-v0 gives 24" in str(info.value)


@pytest.mark.parametrize(
    ("content", "said"),
    [
        (torch.zeros(3), "it holds a Tensor"),
        ({"format": "terl-wrappers/policy", "version": 1, "algorithm": "sac"}, "KeyError"),
    ],
)
def test_a_policy_file_that_is_no_policy_is_named_in_the_error(tmp_path, content, said):
    from terl_wrappers.rl import load_policy

    path = tmp_path / "model.pt"
    torch.save(content, path)
    with pytest.raises(ValueError, match=said) as info:
        load_policy(path)
    assert str(path) in str(info.value) and "pass the model.pt" in str(info.value)


def test_run_info_from_a_renamed_policy_file(tmp_path):
    path = _save_tiny_policy(tmp_path / "anywhere", algorithm="sac_terl")
    renamed = path.with_name("best.pt")
    path.rename(renamed)
    (run,) = find_runs(renamed, needs="model.pt")
    assert run == RunInfo(
        "best", "cheetah-run", "sac_terl", None, CHEETAH, tmp_path / "anywhere", renamed
    )
    assert run.policy_path == renamed


def test_torch_threads_are_set_for_rollouts_and_restored():
    previous = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == previous
    with torch_threads(None):
        assert torch.get_num_threads() == previous
    with pytest.raises(ValueError, match="positive"), torch_threads(0):
        pass


def test_compare_judges_performance_kept_under_any_perturbation_terl_evaluate_knows():
    from terl_wrappers.analysis.comparison import METRICS, compare, run_metrics
    from terl_wrappers.analysis.robustness import EpisodeResult

    rows = []
    for method, kept in (("a", 0.9), ("b", 0.5)):
        for seed, base in enumerate((900.0, 1000.0, 950.0), start=1):
            run = f"walker-walk__{method}__seed{seed}"
            for pert, level, value in (("none", 0.0, base), ("push", 0.67, kept * base)):
                rows.append(
                    EpisodeResult(run, "walker-walk", method, seed, pert, level, 0, value, 1000)
                )
    assert METRICS["kept_push"].label == "performance kept under random pushes (%)"
    result = compare(run_metrics(rows), "a", "b", "kept_push")
    assert result.difference == pytest.approx(40.0) and result.verdict == "better"
