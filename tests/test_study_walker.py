"""The walker study's archive (studies/walker/run.sh --archive / --restore).

The study outlives a sitting and its output folder may not outlive the machine, so finished runs
are kept in the repository and copied back before the sweeps resume. These tests run the real
script on run folders laid out as the sweeps write them, into a temporary archive.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from torch.utils.tensorboard import SummaryWriter

from terl_wrappers.experiments import load_sweep
from terl_wrappers.experiments.report import finished_runs

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "studies" / "walker" / "run.sh"
FINISHED = "walker-walk__sac__seed1"
UNFINISHED = "walker-walk__sac_terl__seed1"
OUTPUTS = ("summary.json", "model.pt", "eval_trajectories.npz")

pytestmark = pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")


def study(mode: str, out: Path, archive: Path) -> str:
    # The script's python is the one running the tests (it scrubs the archived files).
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"
    result = subprocess.run(
        ["bash", str(SCRIPT), mode, str(out)],
        env={**os.environ, "STUDY_ARCHIVE": str(archive), "PATH": path},
        capture_output=True,
        text=True,
        check=True,
    )
    return result.stdout


def write_runs(out: Path) -> None:
    finished = out / "walker" / "runs" / FINISHED
    finished.mkdir(parents=True)
    for name in OUTPUTS:
        (finished / name).write_text(f"{name} of the finished run")
    # As the scripts log: scalars, and the arguments (folders of this machine among them).
    writer = SummaryWriter(str(finished))
    writer.add_text("hyperparameters", f"|output_dir|{out}/walker/runs|")
    for step in (0, 1000):
        writer.add_scalar("eval/return", step / 10, step)
    writer.close()
    (finished / "checkpoint.pt").write_text("replay buffer")
    (finished / ".lock").touch()
    unfinished = out / "walker" / "runs" / UNFINISHED
    unfinished.mkdir()
    (unfinished / "checkpoint.pt").write_text("half-way")
    (out / "walker" / "logs").mkdir()
    (out / "walker" / "logs" / f"{FINISHED}.log").write_text(
        f"{REPO}/.venv/bin/python {out}/code/sac.py --output-dir {out}/walker/runs\nstep 1000\n"
    )


def run_files(folder: Path) -> list[str]:
    return sorted(
        p.name if not p.name.startswith("events.") else "events" for p in folder.iterdir()
    )


def scalars_and_texts(folder: Path) -> tuple[list[tuple[int, float]], list[bytes]]:
    (events,) = folder.glob("events.out.tfevents.*")
    accumulator = EventAccumulator(str(events), size_guidance={"scalars": 0, "tensors": 0})
    accumulator.Reload()
    scalars = [(e.step, e.value) for e in accumulator.Scalars("eval/return")]
    texts = [
        t.tensor_proto.string_val[0] for t in accumulator.Tensors("hyperparameters/text_summary")
    ]
    return scalars, texts


def test_archive_keeps_finished_runs_without_their_checkpoints(tmp_path):
    out, archive = tmp_path / "out", tmp_path / "archive"
    write_runs(out)

    printed = study("--archive", out, archive)

    assert printed.startswith(f"archived walker/{FINISHED} (")
    kept = archive / "walker" / FINISHED
    assert run_files(kept) == sorted([*OUTPUTS, "events"])
    # The folders of this machine are gone from the log and the TensorBoard file; nothing else.
    log = (archive / "walker" / "logs" / f"{FINISHED}.log").read_text()
    assert log == "REPO/.venv/bin/python OUT/code/sac.py --output-dir OUT/walker/runs\nstep 1000\n"
    scalars, texts = scalars_and_texts(kept)
    assert (
        scalars == scalars_and_texts(out / "walker" / "runs" / FINISHED)[0] == [(0, 0), (1000, 100)]
    )
    assert texts == [b"|output_dir|OUT/walker/runs|"]
    assert not (archive / "walker" / UNFINISHED).exists()
    # An archived run is not copied again (the archive is what the repository holds).
    (out / "walker" / "runs" / FINISHED / "summary.json").write_text("changed")
    assert study("--archive", out, archive) == ""
    assert (kept / "summary.json").read_text() == "summary.json of the finished run"


def test_restore_brings_archived_runs_back_as_finished_for_the_sweep(tmp_path):
    out, archive = tmp_path / "out", tmp_path / "archive"
    write_runs(out)
    study("--archive", out, archive)
    fresh = tmp_path / "fresh"
    # A run that this machine started again and interrupted is replaced by the archived one.
    (fresh / "walker" / "runs" / FINISHED).mkdir(parents=True)
    (fresh / "walker" / "runs" / FINISHED / "checkpoint.pt").write_text("restarted")

    printed = study("--restore", fresh, archive)

    assert printed == f"restored walker/{FINISHED} from the archive\n"
    restored = fresh / "walker" / "runs" / FINISHED
    assert run_files(restored) == sorted([*OUTPUTS, "events"])
    assert (fresh / "walker" / "logs" / f"{FINISHED}.log").read_text().endswith("step 1000\n")
    spec = dataclasses.replace(
        load_sweep(REPO / "sweeps" / "study_walker.toml"), output_dir=fresh / "walker"
    )
    assert [run.name for run in finished_runs(spec)] == [FINISHED]
    # A run finished here is kept as it is.
    (restored / "summary.json").write_text("trained here")
    assert study("--restore", fresh, archive) == ""
    assert (restored / "summary.json").read_text() == "trained here"


def load_claims_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "study_walker_claims", REPO / "studies" / "walker" / "claims.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_claims_compare_the_arms_of_a_written_report(tmp_path, capsys):
    claims = load_claims_script()
    report = tmp_path / "walker" / "report"
    report.mkdir(parents=True)
    rows = ["run,task,method,seed,perturbation,level,episode,return,length"]
    # TERL keeps 90% under action noise, SAC 50%; their unperturbed returns overlap.
    for method, kept, returns in (("sac", 0.5, (900, 960, 930)), ("sac_terl", 0.9, (910, 950))):
        for seed, value in enumerate(returns, start=1):
            run = f"walker-walk__{method}__seed{seed}"
            rows += [
                f"{run},walker-walk,{method},{seed},none,0.0,0,{value}.0,1000",
                f"{run},walker-walk,{method},{seed},action_noise,0.1,0,{kept * value},1000",
            ]
    (report / "robustness.csv").write_text("\n".join(rows) + "\n")

    assert claims.main([str(tmp_path)]) == 0
    text = capsys.readouterr().out

    assert "| `sac` | 3 | 930 ± 50.6 |" in text
    assert "## (a) TERL's return is at least SAC's" in text
    assert "| `sac_terl` | `sac` |" in text
    kept = next(
        line for line in text.splitlines() if "kept under action noise" in line and "[" in line
    )
    assert kept.startswith("| Walker Walk |") and kept.endswith("| better |")
    assert "40 [" in kept  # 90% - 50%
    returned = next(
        line for line in text.splitlines() if "| return (unperturbed) | `sac_terl`" in line
    )
    assert returned.endswith("| cannot be told |")
    assert "sac_terl_alpha0" not in text  # arms without runs are left out


def test_claims_without_a_report_say_where_they_looked(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        load_claims_script().main([str(tmp_path)])
    assert exit_.value.code == 2
    assert f"no report under {tmp_path}/walker/report" in capsys.readouterr().err


def test_scrubbing_with_a_python_lacking_tensorboard_says_so(tmp_path, monkeypatch, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "scrub_paths", REPO / "studies" / "scrub_paths.py"
    )
    scrub_paths = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scrub_paths)
    writer = SummaryWriter(str(tmp_path))
    writer.add_text("args", "trained in /machine/folder")
    writer.close()
    events = next(tmp_path.glob("events.out.tfevents.*"))
    # As if tensorboard were not installed (the tests' own imports loaded some of it).
    loader = "tensorboard.backend.event_processing.event_file_loader"
    monkeypatch.setitem(sys.modules, loader, None)
    with pytest.raises(SystemExit) as exit_info:
        scrub_paths.main(["--replace", "/machine/folder=OUT", str(events)])
    assert exit_info.value.code == 2
    assert f"{loader} is missing from {sys.executable}" in capsys.readouterr().err
    assert "trained in /machine/folder" in events.read_bytes().decode(errors="replace")
