"""The confirmatory walker study's archive (studies/walker_confirm/run.sh archive / restore).

The study counts the first study's seeds 1-3 of its three arms as its own: `restore` copies
them, and the study's own archived runs, into the output folder, where the sweep skips them as
finished. These tests run the real script on run folders laid out as the sweep writes them.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from terl_wrappers.experiments import load_sweep
from terl_wrappers.experiments.report import finished_runs

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "studies" / "walker_confirm" / "run.sh"
OUTPUTS = ("summary.json", "model.pt", "eval_trajectories.npz")

pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")


def study(mode: str, out: Path, archive: Path, first: Path) -> str:
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"
    env = {
        **os.environ,
        "CONFIRM_ARCHIVE": str(archive),
        "CONFIRM_SB3_ARCHIVE": str(archive.parent / "archive_sb3"),
        "CONFIRM_EVALUATION_ARCHIVE": str(archive.parent / "evaluation"),
        "FIRST_STUDY_ARCHIVE": str(first),
        "CONFIRM_RESULTS": str(archive.parent / "results"),
    }
    result = subprocess.run(
        ["bash", str(SCRIPT), mode, str(out)],
        env={**env, "PATH": path},
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def finished_run(runs: Path, logs: Path, name: str, text: str, log: str = "") -> None:
    (runs / name).mkdir(parents=True)
    for output in OUTPUTS:
        (runs / name / output).write_text(f"{output} of {text}")
    logs.mkdir(parents=True, exist_ok=True)
    (logs / f"{name}.log").write_text(f"log of {log or text}\n")


def test_restore_brings_the_first_studys_seeds_and_archive_then_archive_keeps_new_runs(tmp_path):
    out, archive, first = tmp_path / "out", tmp_path / "archive", tmp_path / "first"
    # The first study: its three main arms at seeds 1-3, and the strong arm, which is not ours.
    for method in ("sac", "sac_terl", "sac_terl_alpha0", "sac_terl_strong"):
        for seed in (1, 2, 3):
            name = f"walker-walk__{method}__seed{seed}"
            finished_run(first, first / "logs", name, "the first study")
    finished_run(archive, archive / "logs", "walker-walk__sac__seed4", "this study")

    printed = study("restore", out, archive, first)

    runs = out / "walker-confirm" / "runs"
    restored = sorted(p.name for p in runs.iterdir())
    assert len(restored) == 10 and "walker-walk__sac__seed4" in restored
    assert not any("strong" in name for name in restored)
    assert printed.count("restored ") == 10
    spec = dataclasses.replace(
        load_sweep(REPO / "sweeps" / "study_walker_confirm.toml"),
        output_dir=out / "walker-confirm",
    )
    assert sorted(run.name for run in finished_runs(spec)) == restored
    assert len(spec.runs()) == 30
    assert (runs / "walker-walk__sac__seed4" / "model.pt").read_text() == "model.pt of this study"

    # A run trained here is archived once, with this machine's folders scrubbed from its log;
    # restored runs are not archived again, and an unfinished run is not archived at all.
    name = "walker-walk__sac_terl__seed4"
    finished_run(runs, out / "walker-confirm" / "logs", name, "a new run", f"a run in {out}")
    (runs / name / "checkpoint.pt").write_text("replay buffer")
    (runs / "walker-walk__sac_terl_alpha0__seed4").mkdir()
    printed = study("archive", out, archive, first)
    assert printed == f"archived {name} ({folder_size(archive / name)})\n"
    assert sorted(p.name for p in (archive / name).iterdir()) == sorted(OUTPUTS)
    assert (archive / "logs" / f"{name}.log").read_text() == "log of a run in OUT\n"
    assert not (archive / "walker-walk__sac_terl_alpha0__seed4").exists()
    assert study("archive", out, archive, first) == ""

    # The SB3 arm: its own archive, without SB3's own sac.zip, with the wrapper's model.
    sb3_runs = out / "walker-confirm-sb3" / "runs"
    name = "walker-walk__sb3_sac_terl__seed3"
    finished_run(sb3_runs, out / "walker-confirm-sb3" / "logs", name, "an SB3 run")
    for extra in ("sac.zip", "terl_model.pt"):
        (sb3_runs / name / extra).write_text(extra)
    assert study("archive", out, archive, first).startswith(f"archived {name} (")
    kept = tmp_path / "archive_sb3" / name
    assert sorted(p.name for p in kept.iterdir()) == sorted([*OUTPUTS, "terl_model.pt"])
    fresh = tmp_path / "fresh"
    printed = study("restore", fresh, archive, first)
    assert f"restored walker-confirm-sb3/{name}" in printed
    assert (fresh / "walker-confirm-sb3" / "runs" / name / "terl_model.pt").is_file()
    assert len(list((fresh / "walker-confirm" / "runs").iterdir())) == 11


def test_the_evaluation_is_archived_as_far_as_it_goes_and_resumes_from_the_archive(tmp_path):
    out, archive, first = tmp_path / "out", tmp_path / "archive", tmp_path / "first"
    kept = tmp_path / "evaluation"
    evaluation = out / "evaluation"
    evaluation.mkdir(parents=True)
    header = "run,task,method,seed,perturbation,level,episode,return,length\n"
    (evaluation / "robustness.csv").write_text(header + "a,walker-walk,sac,1,none,0.0,0,9.5,1000\n")
    (evaluation / "robustness.csv.settings.json").write_text("{}")
    (evaluation / "commit.txt").write_text("abc\n")
    assert study("archive", out, archive, first) == (
        "archived evaluation/robustness.csv (2 lines)\n"
    )
    assert sorted(p.name for p in kept.iterdir()) == [
        "commit.txt",
        "robustness.csv",
        "robustness.csv.settings.json",
    ]
    assert study("archive", out, archive, first) == ""  # nothing new
    with (evaluation / "robustness.csv").open("a") as csv_file:
        csv_file.write("a,walker-walk,sac,1,none,0.0,1,9.0,1000\n")
    (evaluation / "compression.csv").write_text("the compression rows\n")
    assert study("archive", out, archive, first) == (
        "archived evaluation/robustness.csv (3 lines)\narchived evaluation/compression.csv\n"
    )

    # Another machine goes on from the archive; one that has got further keeps its own.
    fresh = tmp_path / "fresh"
    assert "restored evaluation/robustness.csv (3 lines)" in study("restore", fresh, archive, first)
    for name in ("robustness.csv", "compression.csv", "commit.txt"):
        assert (fresh / "evaluation" / name).read_text() == (kept / name).read_text()
    with (evaluation / "robustness.csv").open("a") as csv_file:
        csv_file.write("a,walker-walk,sac,1,none,0.0,2,8.0,1000\n")
    assert "evaluation" not in study("restore", out, archive, first)
    assert len((evaluation / "robustness.csv").read_text().splitlines()) == 4
    # A stale folder does not overwrite an archive that has got further.
    (evaluation / "robustness.csv").write_text(header)
    assert "robustness" not in study("archive", out, archive, first)
    assert len((kept / "robustness.csv").read_text().splitlines()) == 3


def test_publish_copies_every_output_of_analyze_or_none(tmp_path):
    out, archive, first = tmp_path / "out", tmp_path / "archive", tmp_path / "first"
    evaluation = out / "evaluation"
    names = ["primary.md", "first_study_check.txt"] + [
        f"exploratory/{name}"
        for name in (
            "exploratory.md",
            *(f"{f}.{e}" for f in ("degradation", "paper_aggregate") for e in ("png", "svg")),
        )
    ]
    (evaluation / "exploratory").mkdir(parents=True)
    for name in names[:-1]:
        (evaluation / name).write_text(f"{name} of the analysis")
    # One figure missing: nothing is published.
    result = subprocess.run(
        ["bash", str(SCRIPT), "publish", str(out)],
        env={**os.environ, "CONFIRM_RESULTS": str(tmp_path / "results")},
        capture_output=True,
        text=True,
    )
    assert result.returncode == 1
    assert "paper_aggregate.svg is missing; run `run.sh analyze" in result.stderr
    assert not (tmp_path / "results").exists()

    (evaluation / names[-1]).write_text("the last figure")
    printed = study("publish", out, archive, first)
    assert printed.splitlines() == [f"published {Path(n).name}" for n in names]
    published = tmp_path / "results"
    assert sorted(p.name for p in published.iterdir()) == sorted(Path(n).name for n in names)
    assert (
        published / "degradation.png"
    ).read_text() == "exploratory/degradation.png of the analysis"


# run.sh's functions with a fake `terl_with` (the frozen terl CLI): one row per run folder it
# is given, each call logged.
FAKE_TERL = """
source <(sed '$d' "$0")
terl_with() {
  local out=$1 csv="" arg runs=()
  shift
  while [ $# -gt 0 ]; do
    if [ "$1" = -o ]; then csv=$2; shift; elif [ -d "$1" ]; then runs+=("$(basename "$1")"); fi
    shift
  done
  echo "${runs[*]}" >>"$out/calls"
  { echo "run,x"; for arg in "${runs[@]}"; do echo "$arg,$(wc -l <"$out/calls")"; done; } >"$csv"
}
"""


def run_functions(commands: str) -> None:
    subprocess.run(["bash", "-c", FAKE_TERL + commands, str(SCRIPT)], check=True)


def test_evaluate_computes_rows_only_for_runs_without_them(tmp_path):
    for run in ("a", "b", "c"):
        (tmp_path / "runs" / run).mkdir(parents=True)
    d, csv = tmp_path, tmp_path / "compression.csv"
    add = f"add_runs {d} {csv} compress --seed 0 -- {d}/runs/a/ {d}/runs/b/"
    run_functions(f"{add}\n{add} {d}/runs/c/\n{add} {d}/runs/c/\n")
    # Rows once written are kept (the second call's rows carry its number): c is added alone.
    assert (d / "calls").read_text() == "a b\nc\n"
    assert csv.read_text() == "run,x\na,1\nb,1\nc,2\n"
    assert sorted(p.name for p in d.iterdir()) == ["calls", "compression.csv", "runs"]


def test_a_familys_predictor_is_trained_again_only_when_its_runs_change(tmp_path):
    for run in ("a", "b", "c"):
        (tmp_path / "runs" / run).mkdir(parents=True)
    d, csv = tmp_path, tmp_path / "predictability.csv"
    run_functions(
        f"score_family {d} {csv} {d}/runs/a/ {d}/runs/b/\n"
        f"score_family {d} {csv} {d}/runs/b/ {d}/runs/a/\n"  # the same family
        f"score_family {d} {csv} {d}/runs/a/ {d}/runs/b/ {d}/runs/c/\n"
    )
    assert (d / "calls").read_text() == "a b\na b c\n"
    assert csv.read_text() == "run,x\na,2\nb,2\nc,2\n"


def folder_size(folder: Path) -> str:
    return subprocess.run(
        ["du", "-sh", str(folder)], capture_output=True, text=True, check=True
    ).stdout.split()[0]


def test_the_sweep_trains_the_first_studys_settings(tmp_path):
    first = load_sweep(REPO / "sweeps" / "study_walker.toml")
    confirm = load_sweep(REPO / "sweeps" / "study_walker_confirm.toml")
    old = {(r.method, r.seed): (r.args, r.script) for r in first.runs()}
    for run in confirm.runs():
        if run.seed <= 3:
            assert old[(run.method, run.seed)] == (run.args, run.script)
    assert {run.method for run in confirm.runs()} == {"sac", "sac_terl", "sac_terl_alpha0"}


def load_levels():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "walker_confirm_levels", REPO / "studies" / "walker_confirm" / "levels.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up
    spec.loader.exec_module(module)
    return module


def test_levels_interpolate_where_the_kept_fraction_first_falls_to_each_target():
    levels = load_levels()
    # From nominal (1.0) out: 0.95 at 0.3, 0.6 at 0.5, back up to 0.8 at 0.75, 0.4 at 1.
    curve = [(0.0, 1.0), (0.3, 0.95), (0.5, 0.6), (0.75, 0.8), (1.0, 0.4)]
    assert levels.choose(curve, 0.1) == (pytest.approx(0.33), True)  # 0.3 + 0.05/0.35 * 0.2
    assert levels.choose(curve, 0.3) == (pytest.approx(0.44), True)  # the first crossing counts
    assert levels.choose(curve, 0.5) == (pytest.approx(0.94), True)  # 0.75 + 0.3/0.4 * 0.25
    assert levels.choose(curve, 0.7) == (1.0, False)  # never reached: the grid's last level
    # Lighter mass goes down from 1: interpolation works the same way in either direction.
    assert levels.choose([(1.0, 1.0), (0.9, 0.8)], 0.1) == (pytest.approx(0.95), True)
    assert levels.significant(0.012345) == 0.012 and levels.significant(2.449) == 2.4


def test_levels_read_a_search_csv_and_refuse_an_incomplete_one(tmp_path):
    levels = load_levels()
    rows = ["run,task,method,seed,perturbation,level,episode,return,length"]
    grids = [("none", 0.0)] + [
        (levels.PERTURBATION[side], level)
        for side, grid in levels.SEARCH_GRIDS.items()
        for level in grid
    ]
    for seed, scale in ((1, 1.0), (2, 0.5)):
        for perturbation, level in grids:
            # Return falls linearly with the distance from nominal, the same share for both seeds.
            distance = abs(level - levels.NOMINAL.get(perturbation, 0.0))
            value = 1000 * scale * max(0.0, 1 - distance / 4)
            for episode in range(levels.SEARCH_EPISODES):
                run = f"walker-walk__sac__seed{seed}"
                rows.append(
                    f"{run},walker-walk,sac,{seed},{perturbation},{level},{episode},{value},1"
                )
    search = tmp_path / "search.csv"
    search.write_text("\n".join(rows) + "\n")

    chosen = {(c.side, c.loss): c for c in levels.choose_all(levels.kept_fractions(search))}
    assert chosen[("action_noise", 0.3)].level == pytest.approx(1.2)  # 1 - 1.2/4 = 0.7
    assert chosen[("mass_heavier", 0.5)].level == pytest.approx(3.0)
    # Lighter mass cannot fall more than 20% here (0.2 is 0.8 away from nominal): not reached.
    assert chosen[("mass_lighter", 0.5)] == levels.ChosenLevel("mass_lighter", 0.5, 0.2, False)

    search.write_text("\n".join(rows[:-1]) + "\n")
    with pytest.raises(ValueError, match="not 10 episodes at: walker-walk__sac__seed2 obs_noise"):
        levels.kept_fractions(search)


def load_module(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        f"walker_confirm_{name}", REPO / "studies" / "walker_confirm" / f"{name}.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


MASS = (0.3, 0.5, 0.7, 1.5, 2.0, 2.5)


def write_study_csvs(tmp_path: Path, kept: dict, sizes: dict) -> tuple[Path, Path, Path]:
    """10 seeds per arm; each seed keeps kept[method] + its own offset (%) at every mass level."""
    rows = ["run,task,method,seed,perturbation,level,episode,return,length"]
    comp = ["run,task,method,seed,episode,length,raw_bytes,compressed_bytes,algorithm,decimals"]
    for method in ("sac", "sac_terl", "sac_terl_alpha0"):
        for seed in range(1, 11):
            run = f"walker-walk__{method}__seed{seed}"
            # The seeds spread by +-1.8 points, the ablation's by +-18.
            offset = (seed - 5.5) * (4.0 if method == "sac_terl_alpha0" else 0.4)
            blocks = [("none", 0.0, 900.0)] + [
                ("mass", level, 9 * (kept[method] + offset)) for level in MASS
            ]
            for perturbation, level, value in blocks:
                rows += [
                    f"{run},walker-walk,{method},{seed},{perturbation},{level},{e},{value},1000"
                    for e in range(30)
                ]
            size = sizes[method] + 37 * (seed - 5.5)
            comp += [
                f"{run},walker-walk,{method},{seed},{e},1000,99000,{int(size)},bzip2,1"
                for e in range(30)
            ]
    paths = tmp_path / "robustness.csv", tmp_path / "compression.csv", tmp_path / "levels.json"
    paths[0].write_text("\n".join(rows) + "\n")
    paths[1].write_text("\n".join(comp) + "\n")
    sides = ["mass_lighter"] * 3 + ["mass_heavier"] * 3
    chosen = [
        {"side": s, "loss": 0.1, "level": lv, "reached": True}
        for s, lv in zip(sides, MASS, strict=True)
    ]
    chosen.append({"side": "action_noise", "loss": 0.1, "level": 0.9, "reached": True})
    paths[2].write_text(json.dumps(chosen))
    return paths


def test_primary_analysis_gives_each_of_the_three_verdicts(tmp_path):
    analyze = load_module("analyze")
    # H1: 85 vs 70 points, far apart: holds. H2: 18000 vs 18010 bytes, tight: an effect of
    # 1000 bytes is excluded, does not hold. H3: 85 vs 83.5 points, the ablation's seeds spread
    # widely: neither shown nor excluded at D = 3, cannot be told.
    robustness, compression, levels = write_study_csvs(
        tmp_path,
        kept={"sac": 70.0, "sac_terl": 85.0, "sac_terl_alpha0": 83.5},
        sizes={"sac": 18000.0, "sac_terl": 18010.0, "sac_terl_alpha0": 18000.0},
    )
    metrics = analyze.per_run_metrics(robustness, compression, analyze.study_mass_levels(levels))
    assert metrics["sac_terl"][4]["kept_mass"] == pytest.approx(85.0 - 1.5 * 0.4)
    verdicts = {v.hypothesis.name: v for v in analyze.judge(metrics)}
    assert verdicts["H1"].verdict == "holds"
    assert verdicts["H1"].difference == pytest.approx(15.0)
    assert verdicts["H2"].verdict == "does not hold"
    assert verdicts["H2"].difference == pytest.approx(-10.0, abs=1)  # sac - sac_terl
    assert verdicts["H3"].verdict == "cannot be told"
    # Holm: the smallest raw p is multiplied by 3.
    ranked = sorted(verdicts.values(), key=lambda v: v.p_holds)
    assert ranked[0].p_holds_adjusted == pytest.approx(min(1.0, 3 * ranked[0].p_holds))

    text = analyze.markdown(metrics)
    assert "| **H1** |" in text and "**holds**" in text and "0 of 20" in text
    assert "New seeds only (4-10)" in text and "| H1 | 7, 7 |" in text

    # A run missing a study level is refused, naming it.
    lines = robustness.read_text().splitlines()
    robustness.write_text("\n".join(line for line in lines if "seed3,mass,2.5" not in line))
    lines = [
        ln for ln in lines if not ln.startswith("walker-walk__sac__seed3,") or ",2.5," not in ln
    ]
    robustness.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"sac seed 3: not 30 episodes at mass 2\.5: 0 episodes"):
        analyze.per_run_metrics(robustness, compression, analyze.study_mass_levels(levels))


def test_the_committed_levels_count_the_unreached_lighter_level_twice():
    analyze = load_module("analyze")
    levels = analyze.study_mass_levels(
        REPO / "studies" / "walker_confirm" / "levels" / "levels.json"
    )
    assert levels == [0.2, 0.2, 0.46, 1.3, 1.5, 1.8]
    # The committed search gives the committed levels under the rule.
    rule = load_levels()
    search = REPO / "studies" / "walker_confirm" / "levels" / "search.csv"
    chosen = rule.choose_all(rule.kept_fractions(search))
    committed = json.loads((search.parent / "levels.json").read_text())
    assert [dataclasses.asdict(c) for c in chosen] == committed


def test_the_sb3_arm_keeps_the_first_studys_settings_and_its_behaviour_before_warm_up():
    first = load_sweep(REPO / "sweeps" / "study_walker_sb3.toml")
    confirm = load_sweep(REPO / "sweeps" / "study_walker_confirm_sb3.toml")
    old = {(r.method, r.seed): r.args for r in first.runs()}
    for run in confirm.runs():
        args = dict(run.args)
        # The wrapper had no warm-up when the first study ran: the flag keeps that behaviour.
        assert args.pop("bonus-before-first-update", True) is True
        if run.seed <= 2:
            assert old[(run.method, run.seed)] == args
    assert sorted({r.seed for r in confirm.runs()}) == [1, 2, 3]
    confirm.check_flags(REPO / "examples")  # sb3_study.py's parser takes every flag


def exploratory_inputs(folder: Path) -> tuple[Path, Path, Path, list[str]]:
    """levels.json, robustness and compression CSVs of sac (keeps 60%) and sac_terl (80%), seeds
    1-3, at the study's and the paper's levels; and the robustness CSV's lines."""
    study_levels = {"mass": [0.2, 0.2, 0.46, 1.3, 1.5, 1.8], "action_noise": [0.52, 0.72, 0.96]}
    study_levels["obs_noise"] = [0.27, 0.37, 0.49]
    sides = ["mass_lighter"] * 3 + ["mass_heavier"] * 3
    chosen = [{"side": s, "level": lv} for s, lv in zip(sides, study_levels["mass"], strict=True)]
    chosen += [
        {"side": p, "level": lv} for p in ("action_noise", "obs_noise") for lv in study_levels[p]
    ]
    levels = folder / "levels.json"
    levels.write_text(json.dumps(chosen))
    paper = {"mass": [0.5, 0.75, 1.25, 1.5], "action_noise": [0.05, 0.1, 0.15, 0.2, 0.25, 0.3]}
    paper["obs_noise"] = [0.02, 0.04, 0.06, 0.08, 0.1]
    rows = ["run,task,method,seed,perturbation,level,episode,return,length"]
    comp = ["run,task,method,seed,episode,length,raw_bytes,compressed_bytes,algorithm,decimals"]
    for method, kept in (("sac", 60.0), ("sac_terl", 80.0)):
        for seed in (1, 2, 3):
            run = f"walker-walk__{method}__seed{seed}"
            base = 900.0 + 10 * seed
            # Each seed keeps `kept` (+-1) at every level but x0.2, where it keeps half of it.
            blocks = {("none", 0.0): base}
            for p, levels_of in (*study_levels.items(), *paper.items()):
                for level in levels_of:
                    share = kept / 2 if (p, level) == ("mass", 0.2) else kept + (seed - 2)
                    blocks[(p, level)] = base * share / 100
            for (p, level), value in blocks.items():
                rows += [
                    f"{run},walker-walk,{method},{seed},{p},{level},{e},{value},1000"
                    for e in range(30)
                ]
            size = 18000 + 50 * seed  # the same for both arms
            comp += [
                f"{run},walker-walk,{method},{seed},{e},1000,99000,{size},bzip2,1"
                for e in range(30)
            ]
    robustness, compression = folder / "robustness.csv", folder / "compression.csv"
    robustness.write_text("\n".join(rows) + "\n")
    compression.write_text("\n".join(comp) + "\n")
    return levels, robustness, compression, rows


def test_exploratory_report_compares_the_pairs_on_study_and_paper_levels(tmp_path):
    exploratory = load_module("exploratory")
    levels, robustness, compression, rows = exploratory_inputs(tmp_path)
    metrics = exploratory.metrics_of(levels)
    values = exploratory.per_seed_values(exploratory.read_results(robustness), compression, metrics)
    # x0.2 counts twice, as in H1: (2 * 40 + 4 * 81) / 6 for sac_terl seed 3.
    assert values["sac_terl"][3]["kept_mass_study"] == pytest.approx((2 * 40 + 4 * 81) / 6)
    assert values["sac_terl"][3]["kept_mass_paper"] == pytest.approx(81)
    assert (
        values["sac"][1]["return"] == pytest.approx(910)
        and values["sac"][1]["bzip2_bytes"] == 18050
    )
    verdicts = {
        (c.method, c.baseline, c.metric.key): c for c in exploratory.compare_pairs(values, metrics)
    }
    assert set(verdicts) == {("sac_terl", "sac", m.key) for m in metrics}
    assert verdicts[("sac_terl", "sac", "kept_obs_noise_paper")].difference == pytest.approx(20)
    assert verdicts[("sac_terl", "sac", "kept_obs_noise_paper")].verdict == "better"
    assert verdicts[("sac_terl", "sac", "return")].verdict == "cannot be told"
    assert (
        verdicts[("sac_terl", "sac", "bzip2_bytes")].verdict == "primary: H2, judged in primary.md"
    )

    text = exploratory.write_report(robustness, compression, levels, tmp_path / "report")
    assert "no correction for the many comparisons" in text
    assert "Not compared (an arm not evaluated): `sac_terl` - `sac_terl_alpha0`" in text
    assert "| `sac_terl` | 3 | 930 | 67.3 | 81 |" in text
    for figure in ("degradation", "paper_aggregate"):
        assert (tmp_path / "report" / f"{figure}.png").stat().st_size > 10_000

    robustness.write_text("\n".join(r for r in rows if ",obs_noise,0.49," not in r) + "\n")
    with pytest.raises(ValueError, match=r"sac seed 1 has not 30 episodes at: obs_noise 0.49 \(0"):
        exploratory.per_seed_values(exploratory.read_results(robustness), compression, metrics)


def test_exploratory_report_adds_smoothness_and_bits_under_each_familys_predictor(tmp_path):
    from terl_wrappers.analysis.predictability import RunBits, write_predictability
    from terl_wrappers.analysis.smoothness import METRICS, SmoothnessResult, write_smoothness

    exploratory = load_module("exploratory")
    levels, robustness, compression, _ = exploratory_inputs(tmp_path)
    smooth, episodes = [], {("sac", 0): 0.30, ("sac", 1): 0.32, ("sac_terl", 0): 0.20}
    for method in ("sac", "sac_terl"):
        for seed in (1, 2, 3):
            run = f"walker-walk__{method}__seed{seed}"
            for e in range(2):
                # sac's CAPS is the mean of its two episodes, 0.31; sac_terl's is 0.20.
                caps = episodes.get((method, e), 0.20)
                values = dict.fromkeys(METRICS, 1.0) | {"caps_smoothness": caps + seed / 1000}
                smooth.append(
                    SmoothnessResult(run, "walker-walk", method, seed, e, 1000, 0.025, values)
                )
    write_smoothness(smooth, tmp_path / "smoothness.csv")
    bits = [
        RunBits(f"walker-walk__{m}__seed{s}", "walker-walk", m, s, float("nan"), b + s, 500)
        for m, b in (("sac", 2.0), ("sac_terl", -4.0))
        for s in (1, 2, 3)
    ]
    write_predictability(bits[:3], tmp_path / "scripts.csv")
    write_predictability(bits[3:], tmp_path / "sb3.csv")
    predictability = [tmp_path / "scripts.csv", tmp_path / "sb3.csv"]

    text = exploratory.write_report(
        robustness,
        compression,
        levels,
        tmp_path / "report",
        tmp_path / "smoothness.csv",
        predictability,
    )
    cells = {
        line.split(" | ")[2]: line
        for line in text.splitlines()
        if line.startswith("| `sac_terl` | `sac` |")
    }
    # Lower is more predictable, smoother: better.
    assert (
        "| -6 [-7.74, -4.26] | better |"
        in cells["bits per step, shared predictor, final evaluation"]
    )
    assert "| -0.11 [-0.112, -0.108] | better |" in cells["CAPS smoothness, final evaluation"]
    assert "| 0 [0, 0] | cannot be told" in cells["mean abs. action jerk, final evaluation"]
    # One run under two families' predictors, or half of the inputs: refused.
    write_predictability(bits[:1], tmp_path / "again.csv")
    with pytest.raises(
        ValueError, match=r"sac seed 1 is scored in .*scripts\.csv and .*again\.csv"
    ):
        exploratory.write_report(
            robustness,
            compression,
            levels,
            tmp_path / "report",
            tmp_path / "smoothness.csv",
            [*predictability, tmp_path / "again.csv"],
        )
    with pytest.raises(ValueError, match="give both"):
        exploratory.write_report(
            robustness, compression, levels, tmp_path / "report", tmp_path / "smoothness.csv"
        )


def test_the_check_against_the_first_study_counts_identical_episodes(tmp_path):
    check = load_module("check_first_study")
    header = "run,task,method,seed,perturbation,level,episode,return,length\n"
    old, new = tmp_path / "old.csv", tmp_path / "new.csv"
    old.write_text(
        header + "".join(f"a,walker-walk,sac,1,mass,0.5,{e},800.5,1000\n" for e in range(3))
    )
    rows = [f"a,walker-walk,sac,1,mass,0.5,{e},{800.5 if e else 800.25},1000\n" for e in range(4)]
    new.write_text(header + "".join(rows))
    assert check.compare_returns(new, old) == (
        "3 episodes in both: 2 identical; 1 differ, the most by 0.25 (0.00031 of the return; "
        "a mass 0.5 episode 0)"
    )
    assert check.compare_returns(old, old) == "3 episodes in both: 3 identical"
    (tmp_path / "other.csv").write_text(header + "b,walker-walk,sac,1,none,0.0,0,1.0,1000\n")
    with pytest.raises(ValueError, match="share no episode"):
        check.compare_returns(tmp_path / "other.csv", old)
