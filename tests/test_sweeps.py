"""Sweeps: the grid, the local pool and a real local Ray cluster, kill and resume, retries, report.

Training runs are real (cleanrl_scripts/sac.py and sac_terl.py on cheetah-run with real MuJoCo
physics and gradient updates), only tiny: 200 steps, updates from step 64.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from terl_wrappers.analysis import read_compression, read_results
from terl_wrappers.analysis.predictability import read_predictability
from terl_wrappers.analysis.runs import RunInfo
from terl_wrappers.cli import main
from terl_wrappers.experiments import (
    LocalBackend,
    RayBackend,
    SweepError,
    SweepState,
    load_sweep,
    parse_sweep,
    run_sweep,
)
from terl_wrappers.experiments.backends import find_scripts_dir
from terl_wrappers.experiments.runner import DRY_RUN_NOTE, run_job_plan
from terl_wrappers.experiments.spec import flag_tokens
from terl_wrappers.experiments.state import driver_lock

REPO = Path(__file__).resolve().parents[1]

TINY_FLAGS = """
[args]
total-timesteps = {steps}
learning-starts = 64
batch-size = 16
hidden-dim = 16
buffer-size = 1000
eval-every = {steps}
eval-episodes = 2
max-episode-steps = 40
checkpoint-every = 40
"""


def tiny_sweep(
    folder: Path,
    name: str = "tiny",
    methods: tuple[str, ...] = ("sac", "sac_terl"),
    seeds: tuple[int, ...] = (1,),
    steps: int = 200,
    extra: str = "",
) -> Path:
    """A sweep file of tiny real runs on cheetah-run, writing into ``folder/out``."""
    path = folder / f"{name}.toml"
    text = f"""
        name = "{name}"
        methods = {json.dumps(list(methods))}
        tasks = ["dm_control/cheetah-run-v0"]
        seeds = {list(seeds)}
        output_dir = "{(folder / "out").as_posix()}"
        max_attempts = 2
        {extra}
    """
    path.write_text(textwrap.dedent(text) + TINY_FLAGS.format(steps=steps))
    return path


def run_names(path: Path) -> list[str]:
    return [run.name for run in load_sweep(path).runs()]


# ---------------------------------------------------------------------------- the sweep file
def test_grid_expansion_overrides_and_commands(tmp_path):
    spec = parse_sweep(
        {
            "name": "paperish",
            "methods": ["sac_terl", "sac"],
            "tasks": ["dm_control/walker-walk-v0", "dm_control/cheetah-run-v0"],
            "seeds": 3,
            "resources": {"cpus": 2},
            "args": {"total_timesteps": 1000, "autotune-temperature": False},
            "override": [
                {"methods": ["sac_terl"], "args": {"alpha": 1e-5}},
                {
                    "methods": ["sac_terl"],
                    "tasks": ["dm_control/walker-walk-v0"],
                    "args": {"alpha": 1e-4},
                },
                {"seeds": [3], "args": {"total-timesteps": 50}},
            ],
        }
    )
    runs = {run.name: run for run in spec.runs()}
    assert len(runs) == 2 * 2 * 3
    assert runs["walker-walk__sac_terl__seed1"].args["alpha"] == 1e-4
    assert runs["cheetah-run__sac_terl__seed2"].args["alpha"] == 1e-5
    assert "alpha" not in runs["walker-walk__sac__seed1"].args
    assert runs["cheetah-run__sac__seed3"].args["total-timesteps"] == 50
    flags = runs["walker-walk__sac_terl__seed1"].flags(tmp_path, resume=True, threads=spec.cpus)
    assert flags[:8] == [
        "--env-id",
        "dm_control/walker-walk-v0",
        "--seed",
        "1",
        "--output-dir",
        str(tmp_path),
        "--run-name",
        "walker-walk__sac_terl__seed1",
    ]
    assert "--no-autotune-temperature" in flags and flags[-1] == "--resume"
    assert flags[flags.index("--torch-threads") + 1] == "2"
    assert flags[flags.index("--alpha") + 1] == "0.0001"
    # Defaults: the paper's robustness grids and bzip2.
    assert set(spec.evaluation.perturbations) == {"mass", "action_noise", "obs_noise"}
    assert spec.evaluation.episodes == 30 and spec.compression.algorithm == "bzip2"


def test_variants_run_a_script_with_their_own_flags_seed_major(tmp_path):
    spec = parse_sweep(
        {
            "name": "ablation",
            "methods": ["sac", "sac_terl", "terl_alpha0"],
            "tasks": ["dm_control/walker-walk-v0"],
            "seeds": 2,
            "args": {"alpha": 1e-4},
            "variants": {"terl_alpha0": {"script": "sac_terl", "args": {"alpha": 0.0}}},
            "override": [{"methods": ["terl_alpha0"], "seeds": [2], "args": {"tau": 0.5}}],
        }
    )
    runs = spec.runs()
    # Every method at seed 1 before any at seed 2: a half-done sweep is a comparison already.
    assert [(r.method, r.seed) for r in runs] == [
        ("sac", 1),
        ("sac_terl", 1),
        ("terl_alpha0", 1),
        ("sac", 2),
        ("sac_terl", 2),
        ("terl_alpha0", 2),
    ]
    by_name = {r.name: r for r in runs}
    variant = by_name["walker-walk__terl_alpha0__seed2"]
    assert (
        variant.script_name == "sac_terl"
        and by_name["walker-walk__sac__seed1"].script_name == "sac"
    )
    assert variant.args == {"alpha": 0.0, "tau": 0.5}  # [args], then the variant, then overrides
    assert by_name["walker-walk__sac_terl__seed1"].args == {"alpha": 1e-4}
    plan = run_job_plan(spec, variant, REPO / "cleanrl_scripts")
    assert plan.job.script == "sac_terl.py"
    assert "--run-name" in plan.job.args and "walker-walk__terl_alpha0__seed2" in plan.job.args


def test_a_run_folder_name_gives_the_method_of_a_variant(tmp_path):
    folder = tmp_path / "walker-walk__terl_alpha0__seed3"
    folder.mkdir()
    summary = {"algorithm": "sac_terl", "env_id": "dm_control/walker-walk-v0", "seed": 3}
    (folder / "summary.json").write_text(json.dumps(summary))
    info = RunInfo.from_folder(folder)
    assert (info.method, info.task, info.seed) == ("terl_alpha0", "walker-walk", 3)
    other = tmp_path / "my-run"
    other.mkdir()
    (other / "summary.json").write_text(json.dumps(summary))
    assert RunInfo.from_folder(other).method == "sac_terl"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"variants": {"nope": {"script": "sac", "args": {}}}}, "not one of the sweep's methods"),
        ({"variants": {"sac": {"script": "sac.py"}}}, "file name without .py"),
        ({"variants": {"sac": {"script": "sac", "flags": {}}}}, "unknown key"),
        ({"args": {"seed": 3}}, "--seed is set by the sweep"),
        ({"colour": "red"}, "unknown key"),
        ({"seeds": [1, 1]}, "seed twice"),
        ({"methods": ["sac.py"]}, "file name without .py"),
        ({"tasks": ["dm_control/walker-walk-v0", "other/walker-walk-v0"]}, "same run folder"),
        ({"override": [{"methods": ["rpc"], "args": {"alpha": 1}}]}, "not in the sweep's"),
        ({"evaluation": {"perturbations": {"gravity": [2.0]}}}, "unknown perturbation"),
        ({"resources": {"cpus": 0}}, "cpus must be a positive integer"),
        ({"args": {"alpha": float("nan")}}, "must be finite"),
    ],
)
def test_bad_sweep_files_are_refused(change, message):
    data = {"name": "x", "methods": ["sac"], "tasks": ["dm_control/walker-walk-v0"], "seeds": 1}
    with pytest.raises(ValueError, match=message):
        parse_sweep({**data, **change})


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("seeds = [1, -2]", "seeds = [1, -2]: seeds must be >= 0, got [-2]"),
        (
            "seeds = [1]\n[[override]]\nseeds = [-1]\nargs = { alpha = 1 }",
            "override]] #1.seeds = [-1]: seeds must be >= 0",
        ),
        ("seeds = [1]\n[evaluation]\nseed = -1", "[evaluation] seed must be an integer >= 0"),
        ("seeds = [1]\n[compression]\nseed = -5", "[compression] seed must be an integer >= 0"),
        (
            "seeds = [1]\n[args]\ntotal_timesteps = 100\ntotal-timesteps = 200",
            "[args]: --total-timesteps is given twice, as 'total_timesteps' and "
            "'total-timesteps'; keep one",
        ),
        (
            'seeds = [1]\n[[override]]\nargs = { eval-every = 5, "--eval_every" = 6 }',
            "--eval-every is given twice, as 'eval-every' and '--eval_every'",
        ),
    ],
    ids=["seeds", "override-seeds", "evaluation-seed", "compression-seed", "args", "override"],
)
def test_sweep_files_with_negative_seeds_or_a_flag_spelled_twice_are_refused(
    tmp_path, table, message
):
    path = tmp_path / "bad.toml"
    head = 'name = "x"\nmethods = ["sac"]\ntasks = ["dm_control/walker-walk-v0"]\n'
    path.write_text(head + table + "\n")
    with pytest.raises(ValueError, match=re.escape(message)):
        load_sweep(path)
    assert main(["sweep", "status", str(path)]) == 2


def test_shipped_sweep_files_parse():
    paper = load_sweep(REPO / "sweeps" / "paper.toml")
    assert len(paper.runs()) == 4 * 6 * 20
    assert set(paper.methods) == {"sac", "sac_terl", "sac_lzsac", "sac_rpc"}
    alphas = {r.env_id: r.args["alpha"] for r in paper.runs() if r.method == "sac_terl"}
    assert alphas["dm_control/walker-walk-v0"] == 1e-4
    assert alphas["dm_control/cheetah-run-v0"] == alphas["terl/H1Walk-v0"] == 1e-5
    assert not paper.compression.includes("terl/H1Walk-v0")
    assert paper.evaluation.perturbations["obs_noise"] == (0.02, 0.04, 0.06, 0.08, 0.1)
    small = load_sweep(REPO / "sweeps" / "small.toml")
    assert len(small.runs()) == 8 and set(small.methods) == {"sac", "sac_terl"}
    # Every flag they give, the scripts' own parsers (tyro) read.
    for spec in (paper, small, load_sweep(REPO / "sweeps" / "study_walker.toml")):
        spec.check_flags(REPO / "cleanrl_scripts")


def test_evaluation_grids_and_perturbations_of_a_sweep_file():
    from terl_wrappers.analysis.perturbations import PAPER_GRIDS, STRESS_GRIDS

    data = {"name": "x", "methods": ["sac"], "tasks": ["dm_control/walker-walk-v0"], "seeds": 1}

    def evaluation(table):
        return parse_sweep({**data, "evaluation": table}).evaluation.perturbations

    assert evaluation({}) == PAPER_GRIDS
    assert evaluation({"grid": "stress"}) == STRESS_GRIDS
    assert evaluation({"grid": "stress", "perturbations": ["push", "delay"]}) == {
        "push": STRESS_GRIDS["push"],
        "delay": STRESS_GRIDS["delay"],
    }
    assert evaluation({"perturbations": ["obs_noise"]}) == {"obs_noise": PAPER_GRIDS["obs_noise"]}
    assert evaluation({"perturbations": {"friction": [0.5], "stuck_actions": [0.2, 0.4]}}) == {
        "friction": (0.5,),
        "stuck_actions": (0.2, 0.4),
    }
    for table, said in (
        ({"grid": "hard"}, "unknown grid 'hard'"),
        ({"grid": 3}, "grid must be a grid's name"),
        ({"grid": "stress", "perturbations": {"mass": [2.0]}}, "both grid and a table"),
        ({"perturbations": ["friction"]}, "'friction' has no levels in the paper grid"),
        ({"perturbations": [1, 2]}, "a table of name = \\[levels\\].* or a list of names"),
        ({"perturbations": {"dropped_obs": [2.0]}}, "dropped_obs level 2.0 must be in"),
    ):
        with pytest.raises(ValueError, match=said):
            evaluation(table)


def test_flags_a_script_refuses_are_refused_before_any_run_starts(tmp_path, capsys):
    extra = """
        [variants.sac_alpha]
        script = "sac"
        args = { alpha = 0.0 }

        [[override]]
        methods = ["sac_terl"]
        seeds = [2]
        args = { bogus-flag = 3 }
    """
    methods = ("sac", "sac_terl", "sac_alpha")
    path = tiny_sweep(tmp_path, methods=methods, seeds=(1, 2), extra=textwrap.dedent(extra))
    spec = load_sweep(path)
    with pytest.raises(ValueError) as refused:
        run_sweep(spec, LocalBackend(1), progress=False)
    message = str(refused.value)
    scripts = REPO / "cleanrl_scripts"
    assert message.startswith(f"{path}: {scripts / 'sac.py'} refuses the flags of ")
    # A variant runs another script: sac.py has no --alpha. tyro's words, as plain text.
    assert "cheetah-run__sac_alpha__seed1, cheetah-run__sac_alpha__seed2:" in message
    assert "  Unrecognized options: --alpha, 0.0" in message
    terl = scripts / "sac_terl.py"
    assert f"{terl} refuses the flags of cheetah-run__sac_terl__seed2:" in message
    assert "--bogus-flag, 3" in message and not {"╭", "│", "╰"} & set(message)
    assert "cheetah-run__sac__seed" not in message and "sac_terl__seed1" not in message
    assert not spec.output_dir.exists()  # nothing started, not even a state file
    # A dry run imports no script, so it cannot ask their parsers; it says so. A real run asks.
    assert main(["sweep", "run", str(path), "--dry-run"]) == 0
    printed = capsys.readouterr()
    assert printed.out.startswith(DRY_RUN_NOTE) and "refuses" not in printed.err
    assert main(["sweep", "run", str(path), "--no-progress"]) == 2
    assert "sac.py refuses the flags of" in capsys.readouterr().err
    assert not spec.output_dir.exists()

    # A value the script does not offer is refused too; the variant's flags are now fine.
    text = path.read_text().replace("alpha = 0.0", "").replace("bogus-flag = 3", "tau = 'x'")
    path.write_text(text)
    with pytest.raises(ValueError, match="cheetah-run__sac_terl__seed2:") as refused:
        load_sweep(path).check_flags(scripts)
    assert "--tau" in str(refused.value) and "sac_alpha" not in str(refused.value)


SMUGGLED = '["x", "--run-name=../../escaped", "--output-dir", "/elsewhere"]'
SMUGGLING_TABLES = {
    "args": f"[args]\nwandb-project-name = {SMUGGLED}",
    "variants": f'[variants.sac]\nscript = "sac"\nargs = {{ wandb-project-name = {SMUGGLED} }}',
    "override": f'[[override]]\nmethods = ["sac"]\nargs = {{ wandb-project-name = {SMUGGLED} }}',
}


@pytest.mark.parametrize("table", SMUGGLING_TABLES.values(), ids=SMUGGLING_TABLES)
def test_a_list_value_that_smuggles_flags_is_refused_in_every_table(tmp_path, table, capsys):
    # Its tokens came after the sweep's --run-name and --output-dir, and tyro took the last.
    path = tmp_path / "smuggle.toml"
    out = tmp_path / "sweep"
    head = 'name = "x"\nmethods = ["sac"]\ntasks = ["dm_control/cheetah-run-v0"]\nseeds = [1]\n'
    path.write_text(head + f'output_dir = "{out.as_posix()}"\n' + table + "\n")
    with pytest.raises(
        ValueError, match=r"--wandb-project-name = \[.*'--run-name=\.\./\.\./escaped'"
    ):
        load_sweep(path)
    for command in (["--dry-run"], ["--no-progress"]):
        assert main(["sweep", "run", str(path), *command]) == 2
        assert "starts with '-', so the script would read it as a flag" in capsys.readouterr().err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["smuggle.toml"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ({"wandb-project-name": "--output-dir=/elsewhere"}, "starts with '-'"),
        ({"wandb-project-name": ["x", "-o"]}, "the value '-o' starts with '-'"),
        ({"run-name=../../x": 1}, "'run-name=../../x' is not a flag's name"),
        ({"alpha 1 --output-dir": 1}, "is not a flag's name"),
        ({"run_name": "elsewhere"}, "--run-name is set by the sweep for every run; remove it"),
        ({"output-dir": "/elsewhere"}, "--output-dir is set by the sweep"),
        ({"env-id": "Pendulum-v1"}, "--env-id is set by the sweep"),
        ({"resume": False}, "--resume is set by the sweep"),
        ({"no-resume": True}, "--no-resume (of --resume) is set by the sweep"),
        ({"progress": True}, "--progress is set by the sweep"),
        ({"dims": [[1, 2]]}, "a list's items must be strings, numbers or booleans"),
    ],
)
def test_values_and_names_that_would_be_read_as_flags_are_refused(args, message):
    data = {"name": "x", "methods": ["sac"], "tasks": ["dm_control/walker-walk-v0"], "seeds": 1}
    tables = {
        "[args]": {"args": args},
        "[variants.sac].args": {"variants": {"sac": {"script": "sac", "args": args}}},
        "[[override]] #1.args": {"override": [{"args": args}]},
    }
    for where, change in tables.items():
        with pytest.raises(ValueError, match=re.escape(f"{where}: ") + ".*" + re.escape(message)):
            parse_sweep({**data, **change})


def test_a_task_id_or_a_programmatic_value_that_looks_like_a_flag_is_refused():
    data = {"name": "x", "methods": ["sac"], "seeds": 1}
    with pytest.raises(ValueError, match=r"tasks \['--output-dir=/x'\]: a task id cannot start"):
        parse_sweep({**data, "tasks": ["--output-dir=/x"]})
    with pytest.raises(ValueError, match="starts with '-'"):
        flag_tokens("wandb-project-name", ["x", "--run-name", "y"])  # a RunSpec built in code
    assert flag_tokens("actor-log-std-min", -5.0) == ["--actor-log-std-min", "-5.0"]


def test_negative_numbers_pass_and_lists_only_go_to_sequence_fields(tmp_path):
    data = {"name": "x", "methods": ["sac"], "tasks": ["dm_control/walker-walk-v0"], "seeds": 1}
    scripts = REPO / "cleanrl_scripts"
    # A number cannot name a flag: a negative one is a value, and sac.py's parser reads it so.
    parse_sweep({**data, "args": {"actor-log-std-min": -5.0}}).check_flags(scripts)
    spec = parse_sweep({**data, "args": {"wandb-project-name": ["x", "y"]}})
    with pytest.raises(ValueError) as refused:
        spec.check_flags(scripts)
    assert f"{scripts / 'sac.py'} refuses the flags of walker-walk__sac__seed1:" in str(
        refused.value
    )
    assert "--wandb-project-name = ['x', 'y']: the field takes one value; give it one" in str(
        refused.value
    )
    # A field whose type is a sequence takes a list; one that takes one value, in the same
    # script, does not.
    folder = tmp_path / "scripts"
    folder.mkdir()
    (folder / "seq.py").write_text(textwrap.dedent(ARGS_SCRIPT))
    seq = {**data, "methods": ["seq"]}
    parse_sweep({**seq, "args": {"dims": [1, 2], "tags": ["a"]}}).check_flags(folder)
    with pytest.raises(ValueError, match=r"--label = \['a', 'b'\]: the field takes one value"):
        parse_sweep({**seq, "args": {"dims": [1, 2], "label": ["a", "b"]}}).check_flags(folder)


#: A script that reads its flags with tyro, as cleanrl_scripts/ do, and writes a file when it
#: is imported (``{marker}``: where).
ARGS_SCRIPT = """
    from __future__ import annotations

    import os
    from dataclasses import dataclass

    import tyro

    if os.environ.get("TERL_TEST_MARKER"):
        open(os.environ["TERL_TEST_MARKER"], "w").write("imported")


    @dataclass
    class Args:
        env_id: str = "x"
        seed: int = 1
        output_dir: str = "runs"
        run_name: str | None = None
        resume: bool = False
        progress: bool = True
        torch_threads: int = 0
        dims: tuple[int, ...] = ()
        tags: list[str] | None = None
        label: str = ""


    if __name__ == "__main__":
        tyro.cli(Args)
"""


def test_a_dry_run_imports_no_script(tmp_path, capsys, monkeypatch):
    marker = tmp_path / "imported.txt"
    monkeypatch.setenv("TERL_TEST_MARKER", str(marker))
    folder = tmp_path / "theirs"
    folder.mkdir()
    (folder / "seq.py").write_text(textwrap.dedent(ARGS_SCRIPT))
    path = tmp_path / "theirs.toml"
    text = f"""
        name = "theirs"
        methods = ["seq"]
        tasks = ["dm_control/cheetah-run-v0"]
        seeds = [1]
        output_dir = "{(tmp_path / "out").as_posix()}"
        scripts_dir = "{folder.as_posix()}"
        [args]
        dims = [1, 2]
    """
    path.write_text(textwrap.dedent(text))
    assert main(["sweep", "run", str(path), "--dry-run"]) == 0
    printed = capsys.readouterr().out
    assert not marker.exists()  # the script's top-level code did not run
    assert printed.startswith(DRY_RUN_NOTE + "\n# cheetah-run__seq__seed1: starts\n")
    assert "--dims 1 2" in printed and "no script was imported or run" in printed
    assert not (tmp_path / "out").exists()
    # What the dry run leaves out: the real run's check imports the script (so runs its code).
    load_sweep(path).check_flags(folder)
    assert marker.read_text() == "imported"
    # --help says what --dry-run does not check.
    with pytest.raises(SystemExit):
        main(["sweep", "run", "--help"])
    assert "no script is imported either" in " ".join(capsys.readouterr().out.split())


def test_missing_scripts_folder_and_script_are_clear_errors(tmp_path, capsys):
    path = tiny_sweep(tmp_path)
    with pytest.raises(FileNotFoundError, match="scripts folder not found"):
        find_scripts_dir(tmp_path / "nowhere")
    assert main(["sweep", "run", str(path), "--scripts-dir", str(tmp_path / "nowhere")]) == 2
    assert "scripts folder not found" in capsys.readouterr().err
    (tmp_path / "scripts").mkdir()
    with pytest.raises(FileNotFoundError, match="method 'sac': no script"):
        run_sweep(load_sweep(path), LocalBackend(1), scripts_dir=tmp_path / "scripts")


# ---------------------------------------------------------------- a tiny finished local sweep
@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny grid (sac and sac_terl, one seed) trained by ``terl sweep run`` locally."""
    path = tiny_sweep(tmp_path_factory.mktemp("sweep"))
    assert main(["sweep", "run", str(path), "--jobs", "2", "--no-progress"]) == 0
    return path


def test_local_sweep_trains_every_run_and_skips_them_after(finished, capsys):
    spec = load_sweep(finished)
    state = SweepState.load(spec.state_path)
    for name in run_names(finished):
        assert (spec.runs_dir / name / "summary.json").is_file()
        assert (spec.runs_dir / name / "model.pt").is_file()
        record = state.job("runs", name)
        assert record["status"] == "done" and len(record["attempts"]) == 1
        assert record["attempts"][0]["outcome"] == "done"
    summary = spec.runs_dir / run_names(finished)[0] / "summary.json"
    mtime = summary.stat().st_mtime_ns
    capsys.readouterr()
    assert main(["sweep", "run", str(finished), "--no-progress"]) == 0
    assert "0 run(s) trained now, 2 already done, 0 failed" in capsys.readouterr().out
    state = SweepState.load(spec.state_path)
    assert all(len(state.job("runs", n)["attempts"]) == 1 for n in run_names(finished))
    assert summary.stat().st_mtime_ns == mtime
    assert [inv["argv"][:2] for inv in state.data["invocations"]] == [["sweep", "run"]] * 2

    assert main(["sweep", "status", str(finished), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [(r["run"], r["status"]) for r in rows] == [(n, "done") for n in run_names(finished)]


def test_report_evaluates_finished_runs_and_writes_tables_and_figures(finished, capsys):
    extra = """
        [evaluation]
        episodes = 1
        max_episode_steps = 10
        [evaluation.perturbations]
        mass = [0.5]
        action_noise = [0.2]
        [compression]
        rollout_episodes = 1
        max_episode_steps = 10
    """
    # The same sweep with small evaluation grids (the finished runs are reused).
    path = finished.with_name("tiny_report.toml")
    path.write_text(finished.read_text().replace("max_attempts = 2", textwrap.dedent(extra)))
    spec = load_sweep(path)
    assert main(["sweep", "report", str(path), "--jobs", "2", "--no-progress"]) == 0
    report = spec.report_dir
    rows = read_results(report / "robustness.csv")
    assert {(r.method, r.perturbation, r.level) for r in rows} == {
        (m, p, level)
        for m in ("sac", "sac_terl")
        for p, level in (("none", 0.0), ("mass", 0.5), ("action_noise", 0.2))
    }
    assert {(r.method, r.length) for r in read_compression(report / "compression.csv")} == {
        ("sac", 10),
        ("sac_terl", 10),
    }
    tables = (report / "tables.md").read_text()
    assert "| Cheetah Run |" in tables and "Performance kept under mass change" in tables
    readme = (report / "README.md").read_text()
    assert "terl sweep report" in readme and "Runs finished: 2 of 2" in readme
    figures = ("learning_curves", "robustness", "compression", "actions_cheetah-run")
    for figure in (*figures, "gait_cheetah-run"):
        assert (report / f"{figure}.png").stat().st_size > 0
        assert f"]({figure}.png)" in readme
    assert "Performance kept under action noise" in readme  # the tables are in the README
    bits = {r.method: r for r in read_predictability(report / "predictability.csv")}
    assert set(bits) == {"sac", "sac_terl"} and np.isnan(bits["sac"].own_bits)
    assert np.isfinite(bits["sac_terl"].own_bits) and np.isfinite(bits["sac"].shared_bits)
    assert "Bits per step of the evaluation actions" in readme

    # A second report evaluates nothing again.
    state = SweepState.load(spec.state_path)
    attempts = {n: len(state.job("evaluations", n)["attempts"]) for n in run_names(path)}
    assert attempts == dict.fromkeys(run_names(path), 1)
    assert main(["sweep", "report", str(path), "--no-progress"]) == 0
    state = SweepState.load(spec.state_path)
    assert {n: len(state.job("evaluations", n)["attempts"]) for n in attempts} == attempts
    # A run trained again (a new summary.json) is evaluated again, the others are kept.
    retrained, kept = run_names(path)
    summary = spec.runs_dir / retrained / "summary.json"
    os.utime(summary, ns=(summary.stat().st_atime_ns, summary.stat().st_mtime_ns + 10**9))
    assert main(["sweep", "report", str(path), "--no-progress"]) == 0
    state = SweepState.load(spec.state_path)
    assert len(state.job("evaluations", retrained)["attempts"]) == 2
    assert len(state.job("evaluations", kept)["attempts"]) == 1
    assert len(read_results(report / "robustness.csv")) == len(rows)  # replaced, not added


def test_report_of_the_stress_grid_with_smoothness_tables_and_figures(finished, capsys):
    from terl_wrappers.analysis.perturbations import STRESS_GRIDS
    from terl_wrappers.analysis.smoothness import read_smoothness

    extra = """
        [evaluation]
        episodes = 1
        max_episode_steps = 10
        grid = "stress"
        perturbations = ["delay", "dropped_obs"]
        [compression]
        rollout_episodes = 1
        max_episode_steps = 10
    """
    path = finished.with_name("tiny_stress.toml")
    path.write_text(finished.read_text().replace("max_attempts = 2", textwrap.dedent(extra)))
    spec = load_sweep(path)
    assert main(["sweep", "report", str(path), "--no-progress"]) == 0
    report = spec.report_dir
    blocks = {(r.perturbation, r.level) for r in read_results(report / "robustness.csv")}
    assert blocks == {
        ("none", 0.0),
        *(("delay", level) for level in STRESS_GRIDS["delay"]),
        *(("dropped_obs", level) for level in STRESS_GRIDS["dropped_obs"]),
    }
    readme = (report / "README.md").read_text()
    assert "Performance kept under action delay" in readme
    assert "Performance kept under dropped observations" in readme
    # Smoothness of every run's final evaluation (2 episodes each): CSV, table and figure.
    rows = read_smoothness(report / "smoothness.csv")
    assert sorted({(r.method, r.episode) for r in rows}) == [
        (m, e) for m in ("sac", "sac_terl") for e in (0, 1)
    ]
    assert "## Smoothness of the evaluation actions" in readme and "| `sac_terl` | 1 |" in readme
    for suffix in ("png", "svg"):
        assert (report / f"smoothness.{suffix}").stat().st_size > 0
    assert "](smoothness.png)" in readme


# --------------------------------------------------------------------------------------- Ray
@pytest.mark.requires("ray")
def test_sweep_on_a_local_ray_cluster(tmp_path, monkeypatch):
    import ray

    # Ray's workers default to niceness 15: on a shared machine the runs would crawl.
    monkeypatch.setenv("RAY_worker_niceness", "0")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        spec = load_sweep(tiny_sweep(tmp_path, name="on-ray"))
        backend = RayBackend()  # uses the Ray this process started
        result = run_sweep(spec, backend, progress=False, argv=["sweep", "run"])
        backend.close()
        assert ray.is_initialized()  # the backend leaves a Ray it did not start alone
    finally:
        ray.shutdown()
    assert sorted(result.done) == sorted(r.name for r in spec.runs()) and not result.failed
    state = SweepState.load(spec.state_path)
    assert state.data["invocations"][-1]["backend"] == "ray"
    for run in spec.runs():
        assert json.loads((spec.runs_dir / run.name / "summary.json").read_text())["seed"] == 1
        assert state.job("runs", run.name)["status"] == "done"


# ------------------------------------------------------------------------ kill and resume
def _processes_of(run_name: str) -> list[int]:
    """PIDs of processes whose command line names the run (the training script)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if run_name.encode() in cmdline and b"cleanrl_scripts" in cmdline:
                pids.append(int(entry.name))
    return pids


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_a_killed_sweep_resumes_interrupted_runs_from_their_checkpoints(tmp_path):
    path = tiny_sweep(tmp_path, name="killed", methods=("sac",), steps=300)
    spec = load_sweep(path)
    (name,) = run_names(path)
    folder = spec.runs_dir / name
    driver = subprocess.Popen(
        [sys.executable, "-m", "terl_wrappers.cli", "sweep", "run", str(path), "--no-progress"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 120
    while not (folder / "checkpoint.pt").is_file():
        assert driver.poll() is None, "the sweep ended before its run wrote a checkpoint"
        assert time.monotonic() < deadline
        time.sleep(0.05)
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    # The training script dies with its driver: nothing keeps writing into the run folder.
    deadline = time.monotonic() + 30
    while _processes_of(str(tmp_path)):
        assert time.monotonic() < deadline, "the training script outlived its killed driver"
        time.sleep(0.1)
    assert not (folder / "summary.json").is_file()
    assert SweepState.load(spec.state_path).job("runs", name)["status"] == "running"

    assert main(["sweep", "run", str(path), "--no-progress"]) == 0
    record = SweepState.load(spec.state_path).job("runs", name)
    assert [(a["outcome"], a["resumed"]) for a in record["attempts"]] == [
        ("interrupted", False),
        ("done", True),
    ]
    assert record["command"][-1] == "--resume"
    assert json.loads((folder / "summary.json").read_text())["steps"] == 300


def test_one_driver_per_output_directory(tmp_path):
    spec = load_sweep(tiny_sweep(tmp_path))
    with driver_lock(spec.output_dir), pytest.raises(SweepError, match="another terl sweep"):
        run_sweep(spec, LocalBackend(1), progress=False)


# ------------------------------------------------------------------------ failures, retries
FAKE_SCRIPTS = {
    # Fails on its first attempt, finishes on the second.
    "flaky": """
        folder.parent.mkdir(parents=True, exist_ok=True)
        marker = folder.with_suffix(".tried")
        if not marker.exists():
            marker.touch()
            raise RuntimeError("first attempt fails")
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "summary.json").write_text("{}")
    """,
    "broken": """
        raise RuntimeError(f"boom in {folder.name}")
    """,
    # A flag the script does not know: a usage error, exit status 2.
    "badflag": """
        sys.exit(2)
    """,
    # tyro's usage error from a script the driver cannot check first (no Args under __main__).
    "tyrousage": """
        import dataclasses
        import tyro

        @dataclasses.dataclass
        class Options:
            output_dir: str = ""

        tyro.cli(Options, args=["--bogus-flag", "3"], prog="tyrousage.py")
    """,
}


def fake_scripts(folder: Path) -> Path:
    """Stand-ins for training scripts that read the sweep's flags and fail on purpose."""
    folder.mkdir()
    for name, body in FAKE_SCRIPTS.items():
        head = """
            import argparse, sys
            from pathlib import Path
            parser = argparse.ArgumentParser()
            parser.add_argument("--output-dir")
            parser.add_argument("--run-name")
            args, _ = parser.parse_known_args()
            folder = Path(args.output_dir) / args.run_name
        """
        (folder / f"{name}.py").write_text(textwrap.dedent(head) + textwrap.dedent(body))
    return folder


def test_failed_runs_are_recorded_and_retried_a_bounded_number_of_times(tmp_path, capsys):
    scripts = fake_scripts(tmp_path / "scripts")
    path = tiny_sweep(tmp_path, methods=("flaky", "broken", "badflag"))
    path.write_text(path.read_text().replace("max_attempts = 2", "max_attempts = 3"))
    spec = dataclasses.replace(load_sweep(path), scripts_dir=scripts)
    result = run_sweep(spec, LocalBackend(2), progress=False)
    assert result.done == ["cheetah-run__flaky__seed1"]
    assert sorted(result.failed) == ["cheetah-run__badflag__seed1", "cheetah-run__broken__seed1"]
    state = SweepState.load(spec.state_path)
    flaky = state.job("runs", "cheetah-run__flaky__seed1")
    assert [a["outcome"] for a in flaky["attempts"]] == ["failed", "done"]
    assert "RuntimeError: first attempt fails" in flaky["attempts"][0]["error"]
    broken = state.job("runs", "cheetah-run__broken__seed1")
    assert broken["status"] == "failed"
    assert [a["returncode"] for a in broken["attempts"]] == [1, 1, 1]
    assert all("boom in cheetah-run__broken__seed1" in a["error"] for a in broken["attempts"])
    badflag = state.job("runs", "cheetah-run__badflag__seed1")
    assert [a["returncode"] for a in badflag["attempts"]] == [2]  # usage errors: no retry

    # The failures stay visible, and are not retried again unless asked.
    args = ["sweep", "status", str(path)]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "1 done, 2 failed" in out
    assert "cheetah-run__broken__seed1: failed, 3 failed attempt(s): RuntimeError: boom" in out
    run = ["sweep", "run", str(path), "--scripts-dir", str(scripts), "--no-progress"]
    assert main(run) == 1
    state = SweepState.load(spec.state_path)
    assert len(state.job("runs", "cheetah-run__broken__seed1")["attempts"]) == 3
    assert main([*run, "--retry-failed", "--max-attempts", "2"]) == 1
    state = SweepState.load(spec.state_path)
    assert len(state.job("runs", "cheetah-run__broken__seed1")["attempts"]) == 5
    assert state.job("runs", "cheetah-run__flaky__seed1")["status"] == "done"


def test_an_unreadable_checkpoint_fails_at_once(tmp_path, capsys):
    path = tiny_sweep(tmp_path, methods=("sac",))
    path.write_text(path.read_text().replace("max_attempts = 2", "max_attempts = 3"))
    spec = load_sweep(path)
    (damaged,) = (run.name for run in spec.runs())
    checkpoint = spec.runs_dir / damaged / "checkpoint.pt"
    checkpoint.parent.mkdir(parents=True)
    checkpoint.write_bytes(b"PK\x03\x04" + bytes(200))  # the start of a torch file, cut off
    result = run_sweep(spec, LocalBackend(1), progress=False)
    assert result.failed == [damaged]
    state = SweepState.load(spec.state_path)

    # The same checkpoint would fail every attempt (3 before): one, then the reason.
    record = state.job("runs", damaged)
    assert [(a["resumed"], a["returncode"]) for a in record["attempts"]] == [(True, 1)]
    reason = record["attempts"][0]["error"].splitlines()[-1]
    assert reason.startswith(
        f"[terl sweep] run checkpoint {checkpoint.resolve()} cannot be read: it is truncated"
    )
    assert reason.endswith(
        f"Delete {checkpoint.parent.resolve()} to train the run from "
        "scratch, or put a readable checkpoint back and run with --retry-failed"
    )
    assert "weights_only" not in record["attempts"][0]["error"]
    assert checkpoint.read_bytes() == b"PK\x03\x04" + bytes(200)  # kept for whoever looks
    assert main(["sweep", "status", str(path)]) == 0
    assert f"{damaged}: failed, 1 failed attempt(s): {reason}" in capsys.readouterr().out


def test_an_unreadable_policy_fails_its_evaluation_at_once(tmp_path):
    path = tiny_sweep(tmp_path, methods=("sac",))
    path.write_text(path.read_text().replace("max_attempts = 2", "max_attempts = 3"))
    spec = load_sweep(path)
    (damaged,) = (run.name for run in spec.runs())
    folder = spec.runs_dir / damaged
    folder.mkdir(parents=True)
    (folder / "summary.json").write_text('{"algorithm": "sac", "seed": 1}')
    (folder / "model.pt").write_bytes(b"PK\x03\x04" + bytes(200))  # a torch file, cut off
    assert main(["sweep", "report", str(path), "--no-progress"]) == 2  # nothing to report
    # The same file would fail every attempt (3 before): one, then the reason.
    (attempt,) = SweepState.load(spec.state_path).job("evaluations", damaged)["attempts"]
    reason = attempt["error"].splitlines()[-1]
    assert f"policy file {(folder / 'model.pt').resolve()} cannot be read" in reason
    assert reason.endswith("then report with --retry-failed")


def test_usage_errors_of_a_script_checked_only_when_it_runs_read_as_text(tmp_path, capsys):
    scripts = fake_scripts(tmp_path / "scripts")
    path = tiny_sweep(tmp_path, methods=("tyrousage",))
    spec = dataclasses.replace(load_sweep(path), scripts_dir=scripts)
    (usage,) = (run.name for run in spec.runs())
    assert run_sweep(spec, LocalBackend(1), progress=False).failed == [usage]
    # tyro's usage error, drawn in a box, is kept (and shown) as its text; no retry.
    (attempt,) = SweepState.load(spec.state_path).job("runs", usage)["attempts"]
    assert attempt["returncode"] == 2
    assert attempt["error"].splitlines()[-1] == "Unrecognized options: --bogus-flag, 3"
    assert not {"╭", "│", "╰"} & set(attempt["error"])
    assert main(["sweep", "status", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"{usage}: failed, 1 failed attempt(s): Unrecognized options: --bogus-flag, 3" in out


def test_local_backend_pins_each_job_to_its_own_cores(tmp_path):
    cores = sorted(os.sched_getaffinity(0))
    script = tmp_path / "affinity.py"
    script.write_text(
        "import os; print(sorted(os.sched_getaffinity(0)), os.environ['OMP_NUM_THREADS'])"
    )
    from terl_wrappers.experiments import Job

    backend = LocalBackend(jobs=len(cores), cpus=1)
    jobs = [
        Job("runs", f"j{i}", (), tmp_path / f"j{i}.log", script="affinity.py", scripts_dir=tmp_path)
        for i in range(len(cores))
    ]
    outcomes = [f.result() for f in [backend.submit(job) for job in jobs]]
    backend.close()
    assert all(o.ok for o in outcomes)
    printed = [job.log.read_text().splitlines()[-1] for job in jobs]
    assert all(line.endswith(" 1") for line in printed)
    pinned = [line.rsplit(" ", 1)[0] for line in printed]
    assert all(p in {str([c]) for c in cores} for p in pinned)
