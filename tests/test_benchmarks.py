"""Every benchmark under benchmarks/ runs: each at tiny settings, as a user runs it.

The numbers are not checked (timings belong to the benchmarks' own reports, on a quiet
machine); what is checked is that each script runs to its end and prints or writes its table.
The speed benchmarks of the SAC scripts and of the wrapper have tests of their own.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BENCHMARKS = REPO / "benchmarks"


def run(*command: str, cwd: Path | None = None, timeout: int = 300) -> str:
    path = f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"
    env = {**os.environ, "PATH": path, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    done = subprocess.run(
        list(command), capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout
    )
    assert done.returncode == 0, f"{command} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done.stdout


def test_every_benchmark_is_run_by_a_test():
    """A benchmark added without a test would break unseen: each script under benchmarks/ must be
    run (``BENCHMARKS / "name"``) by this file, test_bench_sac_speed.py or
    test_bench_wrapper_overhead.py."""
    tests = "".join(path.read_text() for path in Path(__file__).parent.glob("test_bench*.py"))
    scripts = sorted(p.name for p in BENCHMARKS.iterdir() if p.suffix in (".py", ".sh"))
    assert len(scripts) >= 10
    assert [name for name in scripts if f'BENCHMARKS / "{name}"' not in tests] == []


def test_bench_startup_times_its_commands():
    out = run(sys.executable, str(BENCHMARKS / "bench_startup.py"), "--repeats", "1")
    assert "|" in out and "terl" in out


def test_bench_vector_wrapper_compares_the_vector_wrapper_with_single_wrappers():
    out = run(sys.executable, str(BENCHMARKS / "bench_vector_wrapper.py"), "--num-envs", "2",
              "--rounds", "1", "--block", "5")  # fmt: skip
    assert "|" in out


@pytest.mark.requires("h1")
def test_bench_h1_walk_times_the_h1_task():
    out = run(sys.executable, str(BENCHMARKS / "bench_h1_walk.py"), "--steps", "20",
              "--rounds", "1")  # fmt: skip
    assert "|" in out or "steps" in out


def test_bench_learning_trains_reports_and_writes_where_it_is_told(tmp_path):
    out = run(sys.executable, str(BENCHMARKS / "bench_learning.py"), "--scripts", "sac",
              "--env-ids", "dm_control/cheetah-run-v0", "--seeds", "1", "--steps", "600",
              "--eval-every", "300", "--learning-starts", "300", "--eval-episodes", "1",
              "--workers", "1", "--output-dir", str(tmp_path / "runs"),
              "--results-dir", str(tmp_path / "results"))  # fmt: skip
    assert "| dm_control/cheetah-run-v0 | sac |" in out
    report = (tmp_path / "results" / "learning.md").read_text()
    assert "600 env steps per run" in report and "(1 deterministic episodes)" in report
    assert list((tmp_path / "results").glob("learning_curves*.png"))
    assert (tmp_path / "runs" / "cheetah-run__sac__seed1" / "summary.json").is_file()


def test_analysis_chain_runs_every_command_on_a_run(tmp_path):
    if shutil.which("bash") is None:
        pytest.skip("needs bash")
    runs = tmp_path / "runs"
    archived = REPO / "studies" / "walker" / "archive" / "walker" / "walker-walk__sac__seed1"
    shutil.copytree(archived, runs / archived.name)
    out_dir = tmp_path / "out"
    run("bash", str(BENCHMARKS / "analysis_chain.sh"), str(runs), str(out_dir), "1", "150")
    for name in ("robustness.csv", "compression.csv", "tables.md", "gait_filmstrip.png"):
        assert (out_dir / name).is_file(), name
    assert list((out_dir / "videos").glob("*.mp4"))


def test_bench_threads_times_each_count_beside_busy_processes_and_stops_them(tmp_path):
    results = tmp_path / "threads.md"
    out = run(sys.executable, str(BENCHMARKS / "bench_threads.py"), "--busy", "0", "1",
              "--threads", "1", "--steps", "150", "--learning-starts", "256", "--repeats", "1",
              "--results", str(results))  # fmt: skip
    assert "| 0 | 1 |" in out and "| 1 | 1 |" in out
    assert "spin loops at nice 19" in results.read_text()
    spinners = subprocess.run(["pgrep", "-f", "os.nice(int(sys.argv"], capture_output=True)
    assert spinners.stdout == b"", "a busy process outlived the benchmark"
