"""benchmarks/bench_wrapper_overhead.py at tiny settings: it runs and prints its table."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BENCHMARKS = REPO / "benchmarks"
SCRIPT = BENCHMARKS / "bench_wrapper_overhead.py"
TINY = ["--env-id", "Pendulum-v1", "--steps", "200", "--learning-starts", "100"]
TINY += ["--heldout", "50", "--torch-threads", "1"]
ROWS = [
    "bare env step, median",
    "frozen wrapper step, median",
    "inference overhead, median",
    "frozen log q vs float64, max error",
    "inference + amortized training, mean",
    "updates during the training measurement",
    "held-out NLL before -> after 300 steps",
]


def run_bench(*extra: str) -> list[list[str]]:
    """The table's rows, split into cells (header and separator first)."""
    done = subprocess.run(
        [sys.executable, str(SCRIPT), *TINY, *extra],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=REPO,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0] == "# TERL wrapper overhead on Pendulum-v1"
    assert lines[1].startswith("machine: ") and "torch threads 1" in lines[1]
    table = [line for line in lines if line.startswith("|")]
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in table]


def test_table_has_a_column_for_this_tree():
    header, separator, *rows = run_bench()
    assert header == ["measurement", "this tree", "target"]
    assert separator == ["---"] * 3
    assert [row[0] for row in rows] == ROWS
    assert all(len(row) == 3 for row in rows)
    assert rows[1][1].endswith(" us") and rows[2][2] == "<= 60 us"
    error = re.fullmatch(r"(\S+) of max\(abs\(log q\), 1\)", rows[3][1])
    assert error and float(error[1]) < 1e-5  # float32 arithmetic, not a wrong formula
    assert rows[5][1] == "25 over 200 steps"  # train_every 8 from step 100, 200 steps on


@pytest.mark.skipif(
    shutil.which("git") is None or not (REPO / ".git").exists(), reason="needs a git checkout"
)
def test_baseline_commit_is_measured_beside_this_tree():
    header, separator, *rows = run_bench("--baseline", "HEAD")
    assert header[0] == "measurement" and header[1].startswith("baseline ")
    assert header[2:] == ["this tree", "target"]
    assert separator == ["---"] * 4
    names = [row[0] for row in rows]
    assert names == [*ROWS[:4], "frozen log q, this tree vs baseline", *ROWS[4:]]
    assert all(len(row) == 4 for row in rows)
    assert rows[4][1] == "" and rows[4][3] == ""
    pattern = r"\d+/200 identical, max diff \S+ of max\(abs\(log q\), 1\)"
    assert re.fullmatch(pattern, rows[4][2]), rows[4][2]
