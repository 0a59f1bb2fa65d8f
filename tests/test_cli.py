"""End-to-end tests of the ``terl`` command on tiny run folders (real MuJoCo, real rendering)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from torch.utils.tensorboard import SummaryWriter

from terl_wrappers import make_env
from terl_wrappers.analysis import read_compression, read_results
from terl_wrappers.analysis.tables import scores_from_runs, scores_table
from terl_wrappers.cli import main
from terl_wrappers.rl import (
    Policy,
    SquashedGaussianActor,
    evaluate,
    save_policy,
    write_summary,
)
from terl_wrappers.spaces import ActionNormalizer

CHEETAH = "dm_control/cheetah-run-v0"


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``runs/`` as the training scripts write it: 2 methods x 2 seeds of untrained policies."""
    root = tmp_path_factory.mktemp("cli") / "runs"
    env = make_env(CHEETAH, max_episode_steps=20)
    action_normalizer = ActionNormalizer(env.action_space)
    for method in ("sac_terl", "sac"):
        for seed in (1, 2):
            torch.manual_seed(seed + 10 * (method == "sac"))
            policy = Policy(SquashedGaussianActor(17, 6, hidden_dim=16)).eval()
            folder = root / f"cheetah-run__{method}__seed{seed}"
            save_policy(folder / "model.pt", policy, algorithm=method, env_id=CHEETAH)
            result = evaluate(policy, env, action_normalizer, 2, seed=0)
            result.save(folder / "eval_trajectories.npz")
            write_summary(
                folder / "summary.json",
                {
                    "algorithm": method,
                    "env_id": CHEETAH,
                    "seed": seed,
                    "eval_return_mean": result.mean_return,
                },
            )
            writer = SummaryWriter(str(folder))
            for step in range(0, 401, 100):
                writer.add_scalar("eval/return", step / 10 + seed, step)
            writer.close()
    return root


def _non_empty(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 0


def test_evaluate_tables_and_robustness_plot(runs, tmp_path, capsys):
    out = tmp_path / "robustness.csv"
    args = [
        "evaluate",
        str(runs),
        "-o",
        str(out),
        "--perturbations",
        "mass",
        "obs_noise",
        "--mass-scales",
        "0.5",
        "--obs-sigmas",
        "0.1",
        "--episodes",
        "1",
        "--max-episode-steps",
        "8",
        "--no-progress",
    ]
    assert main(args) == 0
    rows = read_results(out)
    assert len(rows) == 4 * 3
    assert {(r.perturbation, r.level) for r in rows} == {
        ("none", 0.0),
        ("mass", 0.5),
        ("obs_noise", 0.1),
    }
    assert f"{out}: 12 episodes of 4 runs" in capsys.readouterr().out
    assert main(args) == 0  # resumed: nothing left to do
    assert read_results(out) == rows

    md = tmp_path / "tables.md"
    assert main(["tables", "--robustness", str(out), "--runs", str(runs), "-o", str(md)]) == 0
    text = md.read_text()
    assert scores_table(scores_from_runs(runs)) in text  # the scores come from summary.json
    assert "| Task | TERL | SAC |" in text and "Performance kept under mass change" in text
    assert "Performance kept under observation noise" in text

    assert main(["plot", "robustness", str(out), "-o", str(tmp_path / "fig" / "rob")]) == 0
    printed = capsys.readouterr().out.split()
    assert printed[-2:] == [str(tmp_path / "fig" / "rob.png"), str(tmp_path / "fig" / "rob.svg")]
    assert all(_non_empty(Path(p)) for p in printed[-2:])


def test_compress_and_compression_plot(runs, tmp_path, capsys):
    out = tmp_path / "compression.csv"
    assert main(["compress", str(runs), "-o", str(out)]) == 0
    rows = read_compression(out)
    assert len(rows) == 8 and {r.algorithm for r in rows} == {"bzip2"}
    printed = capsys.readouterr().out
    assert "| Cheetah Run |" in printed and "| All tasks |" in printed
    assert (
        main(
            [
                "compress",
                str(runs / "cheetah-run__sac__seed1"),
                "-o",
                str(out),
                "--algorithm",
                "zlib",
                "--rollout-episodes",
                "1",
                "--max-episode-steps",
                "5",
            ]
        )
        == 0
    )
    assert [(r.length, r.algorithm) for r in read_compression(out)] == [(5, "zlib")]
    assert main(["compress", str(runs), "-o", str(out)]) == 0
    fig = tmp_path / "compression"
    assert main(["plot", "compression", str(out), "-o", str(fig), "--formats", "png"]) == 0
    assert _non_empty(fig.with_suffix(".png")) and not fig.with_suffix(".svg").exists()


def test_learning_and_action_plots(runs, tmp_path):
    assert main(["plot", "learning", str(runs), "-o", str(tmp_path / "learning")]) == 0
    assert _non_empty(tmp_path / "learning.png") and _non_empty(tmp_path / "learning.svg")
    assert (
        main(
            [
                "plot",
                "actions",
                str(runs),
                "-o",
                str(tmp_path / "actions"),
                "--dims",
                "0",
                "3",
                "--steps",
                "15",
            ]
        )
        == 0
    )
    assert _non_empty(tmp_path / "actions.png")


def test_video_gif_and_filmstrip(runs, tmp_path, capsys):
    run = runs / "cheetah-run__sac_terl__seed1"
    video = tmp_path / "gait.mp4"
    assert (
        main(
            [
                "video",
                str(run),
                "-o",
                str(video),
                "--steps",
                "12",
                "--width",
                "64",
                "--height",
                "48",
            ]
        )
        == 0
    )
    assert _non_empty(video) and video.read_bytes()[4:8] == b"ftyp"  # an MP4 container
    assert "gait.mp4: 5 frames at 33.3 fps" in capsys.readouterr().out  # cheetah dt = 0.01 s

    folder = tmp_path / "videos"
    strip = tmp_path / "strip.png"
    assert (
        main(
            [
                "video",
                str(runs / "cheetah-run__sac__seed1"),
                str(run),
                "-o",
                str(folder),
                "--format",
                "gif",
                "--steps",
                "6",
                "--every",
                "3",
                "--width",
                "48",
                "--height",
                "48",
                "--filmstrip",
                str(strip),
                "--frames",
                "3",
                "--frame-every",
                "2",
                "--start",
                "2",
            ]
        )
        == 0
    )
    gifs = sorted(p.name for p in folder.iterdir())
    assert gifs == ["cheetah-run__sac__seed1.gif", "cheetah-run__sac_terl__seed1.gif"]
    assert all((folder / g).read_bytes()[:3] == b"GIF" for g in gifs)
    with Image.open(folder / gifs[0]) as gif:  # 3 steps of 10 ms per frame: real time
        assert gif.n_frames == 3 and gif.info["duration"] == 30
    assert _non_empty(strip) and strip.read_bytes()[:4] == b"\x89PNG"


def test_evaluate_reruns_with_other_settings_are_refused_not_reported_done(runs, tmp_path, capsys):
    out = tmp_path / "robustness.csv"
    args = ["evaluate", str(runs / "cheetah-run__sac__seed1"), "-o", str(out), "--no-progress"]
    args += ["--perturbations", "mass", "--mass-scales", "0.5", "--episodes", "1"]
    assert main([*args, "--max-episode-steps", "8"]) == 0
    text = out.read_text()
    for change, said in (
        (["--max-episode-steps", "9"], "max_episode_steps 8 (now 9)"),
        (["--max-episode-steps", "8", "--seed", "3"], "seed 0 (now 3)"),
        (["--max-episode-steps", "8", "--stochastic"], "deterministic True (now False)"),
        (["--max-episode-steps", "8", "--env-id", CHEETAH], f"env_id None (now '{CHEETAH}')"),
    ):
        capsys.readouterr()
        assert main([*args, *change]) == 2  # was 0, with the old rows
        assert (
            f"terl evaluate: error: {out} holds episodes evaluated with other settings: {said}"
            in (capsys.readouterr().err)
        )
        assert out.read_text() == text
    assert main([*args, "--max-episode-steps", "8"]) == 0


def _copy_runs(runs: Path, to: Path) -> Path:
    import shutil

    shutil.copytree(runs, to)
    return to


def test_evaluate_and_compress_skip_a_run_they_cannot_read(runs, tmp_path, capsys):
    runs = _copy_runs(runs, tmp_path / "runs")
    truncated = runs / "cheetah-run__sac__seed2" / "model.pt"
    truncated.write_bytes(truncated.read_bytes()[:200])
    foreign = runs / "cheetah-run__sac_terl__seed1" / "model.pt"
    torch.save({"array": np.zeros(3)}, foreign)  # a file of another program: numpy inside
    out = tmp_path / "robustness.csv"
    args = ["evaluate", str(runs), "-o", str(out), "--no-progress", "--episodes", "1"]
    args += ["--perturbations", "mass", "--mass-scales", "0.5", "--max-episode-steps", "5"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert (
        f"skipped cheetah-run__sac__seed2: policy file {truncated} cannot be read: it is truncated"
        in err
    )
    assert (
        f"skipped cheetah-run__sac_terl__seed1: policy file {foreign} cannot be read: it holds"
        in err
    )
    assert (
        "terl evaluate: 2 runs skipped, their files could not be read (see above): "
        "cheetah-run__sac__seed2, cheetah-run__sac_terl__seed1"
    ) in err
    assert "weights_only" not in err and "Traceback" not in err
    assert {r.run for r in read_results(out)} == {
        "cheetah-run__sac__seed1",
        "cheetah-run__sac_terl__seed2",
    }

    csv = tmp_path / "compression.csv"
    assert (
        main(
            [
                "compress",
                str(runs),
                "-o",
                str(csv),
                "--rollout-episodes",
                "1",
                "--max-episode-steps",
                "5",
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert f"skipped cheetah-run__sac__seed2: policy file {truncated} cannot be read" in err
    assert "terl compress: 2 runs skipped" in err and "weights_only" not in err
    assert len({r.run for r in read_compression(csv)}) == 2
    assert main(["compress", str(runs), "-o", str(csv)]) == 0  # the npz files are fine


def test_predictability_scores_every_run_and_feeds_compare(runs, tmp_path, capsys):
    from terl_wrappers.analysis.predictability import read_predictability

    csv = tmp_path / "predictability.csv"
    assert main(["predictability", str(runs), "-o", str(csv), "--epochs", "2"]) == 0
    rows = read_predictability(csv)
    assert sorted(r.run for r in rows) == sorted(p.name for p in runs.iterdir())
    # Each run's second evaluation episode (of 20 steps) is scored: its 19 transitions.
    assert all(r.steps == 19 and np.isfinite(r.shared_bits) for r in rows)
    assert all(np.isnan(r.own_bits) for r in rows)  # these runs have no predictor of their own
    printed = capsys.readouterr().out
    assert printed.startswith(f"{csv}: 4 run(s)") and "| Cheetah Run | TERL |" in printed

    robustness = tmp_path / "robustness.csv"
    evaluate = ["evaluate", str(runs), "-o", str(robustness), "--perturbations", "mass"]
    evaluate += ["--mass-scales", "0.5", "--episodes", "1", "--max-episode-steps", "4"]
    assert main([*evaluate, "--no-progress"]) == 0
    compare = ["compare", "--robustness", str(robustness), "--predictability", str(csv)]
    assert main([*compare, "--method", "sac_terl", "--baseline", "sac"]) == 0
    table = capsys.readouterr().out
    assert "| Cheetah Run | bits per step, shared predictor | `sac_terl` | `sac` |" in table


def test_compare_prints_each_metric_and_writes_the_table(tmp_path, capsys):
    from terl_wrappers.analysis.robustness import COLUMNS, EpisodeResult

    rows = [",".join(COLUMNS)]
    for method, returns in (("sac_terl", (50.0, 52.0, 54.0)), ("sac", (40.0, 41.0, 42.0))):
        for seed, value in enumerate(returns, start=1):
            for pert, level, kept in (("none", 0.0, 1.0), ("mass", 0.5, 0.5)):
                run = f"cheetah-run__{method}__seed{seed}"
                result = EpisodeResult(
                    run, "cheetah-run", method, seed, pert, level, 0, value * kept, 9
                )
                rows.append(",".join(result.to_row()))
    csv = tmp_path / "robustness.csv"
    csv.write_text("\n".join(rows) + "\n")
    md = tmp_path / "compare.md"

    args = ["compare", "--robustness", str(csv), "--method", "sac_terl", "--baseline", "sac"]
    assert main([*args, "-o", str(md)]) == 0

    printed = capsys.readouterr().out
    assert md.read_text() in printed
    lines = md.read_text().splitlines()
    assert len(lines) == 4  # header, rule, return, kept under mass change
    assert lines[2].startswith("| Cheetah Run | return (unperturbed) | `sac_terl` | `sac` |")
    assert "| 11 [" in lines[2] and lines[2].endswith("| better |")  # 52 - 41
    assert "| 0 [" in lines[3] and lines[3].endswith("| cannot be told |")  # both keep 50%
    assert main([*args, "--metrics", "compressed_bytes"]) == 2
    assert "has the metric 'compressed_bytes'" in capsys.readouterr().err
    assert main([*args[:-1], "ppo"]) == 2
    assert "no metric of both 'sac_terl' and 'ppo'" in capsys.readouterr().err


def _robustness_csv(path: Path, blocks_of: dict[str, list[tuple[str, float]]]) -> Path:
    """Rows of each run (``cheetah-run__<method>__seed<n>``) at its blocks, 2 episodes each."""
    from terl_wrappers.analysis.robustness import COLUMNS, EpisodeResult

    rows = [",".join(COLUMNS)]
    for run, blocks in blocks_of.items():
        method, seed = run.split("__")[1], int(run[-1])
        for pert, level in [("none", 0.0), *blocks]:
            value = 50.0 + seed if pert == "none" else 20.0 + seed
            for episode in (0, 1):
                result = EpisodeResult(
                    run, "cheetah-run", method, seed, pert, level, episode, value, 9
                )
                rows.append(",".join(result.to_row()))
    path.write_text("\n".join(rows) + "\n")
    return path


def test_compare_refuses_runs_evaluated_on_other_levels_unless_told_which_to_use(tmp_path, capsys):
    full = [("mass", 0.5), ("mass", 1.5), ("action_noise", 0.1)]
    csv = _robustness_csv(
        tmp_path / "robustness.csv",
        {
            "cheetah-run__sac_terl__seed1": full,
            "cheetah-run__sac_terl__seed2": full,
            "cheetah-run__sac__seed1": full,
            "cheetah-run__sac__seed2": [("mass", 0.5)],  # interrupted
        },
    )
    args = ["compare", "--robustness", str(csv), "--method", "sac_terl", "--baseline", "sac"]
    assert main(args) == 2  # was 0, with sac's seed 2 averaged over fewer levels
    err = capsys.readouterr().err
    assert "terl compare: error: the runs of 'sac_terl' and 'sac' on cheetah-run" in err
    assert "cheetah-run__sac__seed2 lacks mass 1.5; action_noise 0.1\n" in err
    assert "--common-levels" in err

    md = tmp_path / "compare.md"
    assert main([*args, "--common-levels", "-o", str(md)]) == 0
    text = md.read_text()
    assert text.startswith(
        "Compared on the levels and episodes all 4 runs of 'sac_terl' and 'sac' on "
        "cheetah-run have: unperturbed; mass 0.5 (episodes 0, 1 of each). Left out: mass 1.5; "
        "action_noise 0.1.\n\n| task |"
    )
    assert "performance kept under mass change" in text and "action noise" not in text
    assert text in capsys.readouterr().out


def test_compare_says_why_a_metric_is_missing_and_refuses_a_csv_of_another_kind(tmp_path, capsys):
    from terl_wrappers.analysis.predictability import RunBits, write_predictability

    names = [f"cheetah-run__{m}__seed{s}" for m in ("sac_terl", "sac") for s in (1, 2)]
    csv = _robustness_csv(tmp_path / "robustness.csv", {n: [("mass", 0.5)] for n in names})
    bits = [
        RunBits(n, "cheetah-run", n.split("__")[1], int(n[-1]), np.nan, float(i), 19)
        for i, n in enumerate(names)
    ]
    bits[0] = RunBits(names[0], "cheetah-run", "sac_terl", 1, np.nan, np.nan, 19)
    bits[1] = RunBits(names[1], "cheetah-run", "sac_terl", 2, np.nan, np.nan, 19)
    predictability = write_predictability(bits, tmp_path / "bits.csv")
    args = ["compare", "--robustness", str(csv), "--method", "sac_terl", "--baseline", "sac"]
    assert main([*args, "--predictability", str(predictability)]) == 0
    captured = capsys.readouterr()
    assert "shared predictor" not in captured.out
    assert (
        "terl compare: bits per step, shared predictor not compared: no run of 'sac_terl' has "
        "it; cheetah-run__sac_terl__seed1: its shared_bits in the predictability results is nan"
    ) in captured.err  # was dropped without a word

    assert main([*args, "--predictability", str(csv)]) == 2
    err = capsys.readouterr().err
    assert f"terl compare: error: {csv} is not a predictability CSV" in err  # was a KeyError


def test_predictability_skips_and_names_a_run_it_cannot_score(runs, tmp_path, capsys):
    runs = _copy_runs(runs, tmp_path / "runs")
    npz = runs / "cheetah-run__sac__seed2" / "eval_trajectories.npz"
    npz.write_bytes(npz.read_bytes()[:60])  # truncated: was a raw BadZipFile traceback
    csv = tmp_path / "bits.csv"
    assert main(["predictability", str(runs), "-o", str(csv), "--epochs", "1"]) == 1
    err = capsys.readouterr().err
    assert f"skipped cheetah-run__sac__seed2: evaluation trajectories {npz} cannot be read" in err
    from terl_wrappers.analysis.predictability import read_predictability

    assert len(read_predictability(csv)) == 3


def test_video_on_a_task_of_other_sizes_is_refused_with_the_sizes(runs, tmp_path, capsys):
    run = runs / "cheetah-run__sac__seed1"
    args = ["video", str(run), "-o", str(tmp_path / "v.gif"), "--steps", "2"]
    args += ["--width", "16", "--height", "16", "--env-id", "dm_control/walker-walk-v0"]
    assert main(args) == 2  # was a matmul error from deep inside the rollout
    err = capsys.readouterr().err
    assert f"terl video: error: policy file {run / 'model.pt'} (trained on {CHEETAH})" in err
    assert "observations of 17 numbers, dm_control/walker-walk-v0 gives 24" in err
    assert not (tmp_path / "v.gif").exists()


def test_errors_for_missing_inputs(runs, tmp_path, capsys):
    assert main(["evaluate", str(tmp_path / "nothing"), "-o", str(tmp_path / "r.csv")]) == 2
    assert "terl evaluate: error:" in capsys.readouterr().err
    assert main(["plot", "robustness", str(tmp_path / "missing.csv")]) == 2
    assert "robustness results not found" in capsys.readouterr().err
    assert main(["tables", "-o", str(tmp_path / "t.md")]) == 2
    assert "at least one of --runs" in capsys.readouterr().err
    assert main(["video", str(runs), "-o", str(tmp_path / "one.mp4")]) == 2
    assert "names one video, but there are 4 runs" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", str(runs), "--perturbations", "gravity"])
    assert exit_info.value.code == 2


def test_help_explains_every_command():
    result = subprocess.run(
        [sys.executable, "-m", "terl_wrappers.cli", "--help"],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
    )
    for command in ("evaluate", "compress", "predictability", "plot", "tables", "compare"):
        assert command in result.stdout
    assert "terl evaluate runs/ -o results/robustness.csv" in result.stdout
    for command in (
        ["evaluate"],
        ["compress"],
        ["plot", "learning"],
        ["tables"],
        ["compare"],
        ["video"],
    ):
        with pytest.raises(SystemExit) as exit_info:
            main([*command, "--help"])
        assert exit_info.value.code == 0


def test_terl_help_and_the_package_start_without_torch_and_choose_mujoco_gl():
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    code = (
        "import os, sys\n"
        "import terl_wrappers\n"
        "from terl_wrappers.cli import main\n"
        "heavy = sorted({'torch', 'gymnasium', 'mujoco', 'matplotlib'} & set(sys.modules))\n"
        "print(heavy, os.environ.get('MUJOCO_GL'))\n"
        "try:\n"
        "    main(['--help'])\n"
        "except SystemExit:\n"
        "    print(sorted({'torch', 'gymnasium', 'mujoco', 'matplotlib'} & set(sys.modules)))\n"
        "print(sorted(n for n in terl_wrappers.__all__ if not hasattr(terl_wrappers, n)))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == "[] egl"  # the package chose the backend, before anything imported MuJoCo
    assert lines[-2] == "[]"  # terl --help, too, imports none of them
    assert lines[-1] == "[]"  # and every public name is there, imported on first use
    assert "usage: terl" in result.stdout


def test_evaluate_a_named_grid_with_levels_of_its_own(runs, tmp_path, capsys):
    from terl_wrappers.analysis.perturbations import STRESS_GRIDS

    out = tmp_path / "stress.csv"
    run = str(runs / "cheetah-run__sac__seed1")
    common = ["-o", str(out), "--episodes", "1", "--max-episode-steps", "5", "--no-progress"]
    args = ["evaluate", run, "--grid", "stress", "--perturbations", "delay", "push", "mass"]
    assert main([*args, "--levels", "push=0.5,1", "--mass-scales", "2", *common]) == 0
    blocks = {(r.perturbation, r.level) for r in read_results(out)}
    assert blocks == {
        ("none", 0.0),
        *(("delay", level) for level in STRESS_GRIDS["delay"]),
        ("push", 0.5),
        ("push", 1.0),
        ("mass", 2.0),
    }
    capsys.readouterr()
    for extra, said in (
        (["--perturbations", "friction"], "the paper grid has no levels for friction"),
        (["--levels", "friction=0.5"], "levels are given for friction, which the paper grid"),
        (
            ["--perturbations", "mass", "--levels", "delay=1"],
            "levels are given for delay, which --perturbations leaves out",
        ),
        (["--levels", "wind=1"], "unknown perturbation 'wind'"),
        (["--levels", "mass=2", "--mass-scales", "3"], "the levels of mass are given twice"),
        (
            ["--perturbations", "delay", "--levels", "delay=2.5"],
            "delay level 2.5 must be a whole number",
        ),
    ):
        assert main(["evaluate", run, *extra, *common]) == 2, extra
        assert said in capsys.readouterr().err, extra
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", run, "--levels", "push", *common])
    assert exit_info.value.code == 2
    assert "is not NAME=LEVELS" in capsys.readouterr().err


def test_smoothness_table_and_figure(runs, tmp_path, capsys):
    csv_path = tmp_path / "smoothness.csv"
    assert main(["smoothness", str(runs), "-o", str(csv_path)]) == 0
    md = tmp_path / "tables.md"
    assert main(["tables", "--smoothness", str(csv_path), "-o", str(md)]) == 0
    text = md.read_text()
    assert "## Smoothness of the evaluation actions" in text
    rows = [line for line in text.splitlines() if line.startswith("| Cheetah Run |")]
    assert [row.split(" | ")[1:3] for row in rows] == [["`sac_terl`", "2"], ["`sac`", "2"]]
    assert " ± " in rows[0] and "mean over runs ± 90% CI" in text
    capsys.readouterr()
    figure = tmp_path / "fig" / "smooth"
    assert main(["plot", "smoothness", str(csv_path), "-o", str(figure)]) == 0
    printed = capsys.readouterr().out.split()
    assert printed == [str(figure) + ".png", str(figure) + ".svg"]
    assert all(_non_empty(Path(p)) for p in printed)
    assert Image.open(printed[0]).size[0] > 1000  # four panels a row
    args = ["plot", "smoothness", str(csv_path), "--metrics", "jerk", "-o", str(figure)]
    assert main(args) == 2
    assert "unknown smoothness metrics ['jerk']" in capsys.readouterr().err
    assert main(["tables", "--smoothness", str(tmp_path / "none.csv")]) == 2
    assert "smoothness results not found" in capsys.readouterr().err
    for command in (["plot", "smoothness"], ["evaluate"]):
        with pytest.raises(SystemExit) as exit_info:
            main([*command, "--help"])
        assert exit_info.value.code == 0
    help_text = capsys.readouterr().out
    assert "dropped_obs" in help_text and "--grid {paper,stress}" in help_text
