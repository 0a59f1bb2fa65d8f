"""bench_sac_speed.py, update_flops.py and profile_sac_update.py run at tiny settings and print
tables of the right shape.

The numbers are not checked (timings belong to the benchmark's own reports); what is checked is
each table's columns and rows, the arithmetic rate beside each script's speed, and the verdict on
sac_terl.py's arithmetic-rate goal, which is also tested on made-up speeds.
"""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BENCHMARKS = REPO / "benchmarks"


def run(*command: str, timeout: int = 300) -> str:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    done = subprocess.run(
        [sys.executable, *command], capture_output=True, text=True, cwd=REPO, env=env,
        timeout=timeout,
    )  # fmt: skip
    assert done.returncode == 0, f"{command} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done.stdout


def table_rows(text: str, header_start: str) -> tuple[list[str], list[list[str]]]:
    """The header cells and the rows' cells of the Markdown table whose header starts so."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header_start))
    header = [cell.strip() for cell in lines[start].strip("|").split("|")]
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip("|").split("|")])
    return header, rows


def test_update_flops_prints_a_row_per_counted_script():
    out = run(str(BENCHMARKS / "update_flops.py"), "--scripts", "sac.py")
    header, rows = table_rows(out, "| code |")
    assert header == ["code", "GFLOP per env step", "vs CleanRL"]
    assert [row[0] for row in rows] == [
        "CleanRL sac_continuous_action.py (its schedule)",
        "sac.py",
    ]
    assert all(len(row) == 3 and float(row[1]) > 0 for row in rows)
    assert rows[0][2] == "1.00x"


def test_profile_sac_update_lists_operations_and_matrix_products():
    out = run(str(BENCHMARKS / "profile_sac_update.py"), "--script", "sac.py", "--updates", "4",
              "--warmup", "2", "--top", "5")  # fmt: skip
    assert "ms per env step without the profiler" in out
    header, rows = table_rows(out, "| operation |")
    assert header == ["operation", "calls per step", "self us per step", "share"]
    assert len(rows) == 5 and all(row[3].endswith("%") for row in rows)
    header, rows = table_rows(out, "| product |")
    assert header == ["product", "input shapes", "calls per step", "us per step", "GFLOP/s"]
    assert rows and {row[0] for row in rows} <= {"aten::mm", "aten::addmm", "aten::bmm",
                                                 "aten::baddbmm"}  # fmt: skip


def test_bench_sac_speed_reports_speed_and_arithmetic_rate_of_each_script(tmp_path):
    results = tmp_path / "sac_speed.md"
    out = run(str(BENCHMARKS / "bench_sac_speed.py"), "--steps", "150", "--learning-starts",
              "256", "--repeats", "1", "--only", "sac.py", "sac_terl.py", "--results",
              str(results))  # fmt: skip
    header, rows = table_rows(out, "| contender |")
    assert header == [
        "contender", "median SPS", "runs", "vs CleanRL", "vs sac.py", "target",
        "per-repeat ratios", "GFLOP per env step", "median GFLOP/s", "GFLOP/s per repeat",
        "GFLOP/s vs sac.py per repeat",
    ]  # fmt: skip
    assert [row[0] for row in rows] == ["sac.py", "sac_terl.py"]
    for row in rows:
        assert len(row) == len(header)
        sps, flops, rate = float(row[1]), float(row[7]), float(row[8])
        assert sps > 0 and flops > 0
        assert rate == pytest.approx(sps * flops, rel=0.02, abs=0.1)  # rounded cells
        assert len(row[9].split(", ")) == 1  # one value per repeat
    assert rows[0][10] == "-" and float(rows[1][10]) > 0
    verdict = re.search(r"sac_terl.py's arithmetic rate over sac.py's, per repeat: ([\d.]+) ", out)
    assert verdict and float(verdict.group(1)) == float(rows[1][10])
    report = results.read_text()  # appended where --results said, not to the project's file
    assert "## " in report and "| sac_terl.py |" in report and "--repeats 1" in report


def test_the_arithmetic_goal_verdict_names_the_repeats_that_missed(monkeypatch):
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    bench = importlib.import_module("bench_sac_speed")
    runs = [
        bench.Contender(bench.SAC, lambda total: [], None, flops_key=bench.SAC),
        bench.Contender(bench.TERL, lambda total: [], None, flops_key=bench.TERL),
    ]
    flops = {bench.SAC: 1e9, bench.TERL: 2e9}
    # sac_terl.py does twice the FLOPs: at half sac.py's SPS it runs at the same rate.
    text = bench.table(runs, {bench.SAC: [100.0, 100.0], bench.TERL: [50.0, 40.0]}, flops)
    assert "per repeat: 1.00, 0.80 (goal: at least 0.85 in every repeat; missed in repeat 2)" in (
        text
    )
    text = bench.table(runs, {bench.SAC: [100.0], bench.TERL: [43.0]}, flops)
    assert "per repeat: 0.86 (goal: at least 0.85 in every repeat; met in every repeat)" in text
    # Without both scripts there is no verdict.
    assert "goal" not in bench.table(runs[:1], {bench.SAC: [100.0]}, flops)
