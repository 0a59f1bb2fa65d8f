"""Where a SAC script's training step spends its time: torch.profiler over its real loop.

Runs a script of ``cleanrl_scripts/`` (its own ``main``, its own loop) on cheetah-run, one torch
thread by default, and profiles ``--updates`` env steps of the update phase, after
``--warmup`` update steps: from the ``--warmup``-th replay sample on (the profiler starts there)
to the final evaluation (where it stops). Prints two Markdown tables:

  * every torch operation (and autograd node) by self CPU time per env step, with its share of
    the profiled operations' total;
  * the matrix products by shape, with the rate each runs at (GFLOP/s).

The profiler adds a few microseconds to every operation and makes the big element-wise copies
slower (it allocates: watch the page faults per step), so the shares are a map, not a timing.
The wall time per step without the profiler is printed too (a separate stretch of steps).

    python benchmarks/profile_sac_update.py [--script sac_terl.py] [--updates 400]
        [--warmup 200] [--batch-size 256] [--threads 1] [--top 25]

Nothing is written.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import resource
import sys
import tempfile
import time
from pathlib import Path

from torch.profiler import ProfilerActivity, profile

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "dm_control/cheetah-run-v0"
MATMULS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name[:-3], ROOT / "cleanrl_scripts" / name)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file runs
    spec.loader.exec_module(module)
    return module


def run(script: str, updates: int, warmup: int, batch_size: int, threads: int):
    """Train ``warmup + 2 * updates`` steps: ``updates`` timed plain, then ``updates`` profiled.

    Returns (ms per step without the profiler, the profiler, minor page faults per profiled
    step, ms per profiled step).
    """
    from terl_wrappers.rl import replay

    module = load_script(script)
    marks: dict[str, float] = {}
    state: dict[str, object] = {"samples": 0}
    sample = replay.ReplayBuffer.sample

    def counting_sample(self, size):
        state["samples"] += 1
        n = state["samples"]
        if n == warmup:
            marks["plain"] = time.perf_counter()
        elif n == warmup + updates:
            marks["plain_end"] = time.perf_counter()
            state["profiler"] = profile(activities=[ProfilerActivity.CPU], record_shapes=True)
            state["profiler"].__enter__()
            state["faults"] = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            marks["profiled"] = time.perf_counter()
        return sample(self, size)

    evaluate = module.evaluate

    def stopping_evaluate(*args, **kwargs):
        if "profiled_end" not in marks and "profiler" in state:
            marks["profiled_end"] = time.perf_counter()
            state["faults"] = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - state["faults"]
            state["profiler"].__exit__(None, None, None)
        return evaluate(*args, **kwargs)

    replay.ReplayBuffer.sample = counting_sample
    module.evaluate = stopping_evaluate
    learning_starts = max(1000, batch_size)
    try:
        with tempfile.TemporaryDirectory() as output_dir:
            args = module.Args(
                env_id=ENV_ID,
                output_dir=output_dir,
                run_name="profile",
                progress=False,
                learning_starts=learning_starts,
                batch_size=batch_size,
                total_timesteps=learning_starts + warmup + 2 * updates - 1,
                eval_every=10**9,
                eval_episodes=1,
                checkpoint_every=10**9,
                torch_threads=threads,
            )
            with contextlib.redirect_stdout(io.StringIO()):  # the script's own report
                module.main(args)
    finally:
        replay.ReplayBuffer.sample = sample
    plain_ms = 1e3 * (marks["plain_end"] - marks["plain"]) / updates
    profiled_ms = 1e3 * (marks["profiled_end"] - marks["profiled"]) / updates
    return plain_ms, state["profiler"], state["faults"] / updates, profiled_ms


def matmul_flops(name: str, shapes: list[list[int]]) -> int:
    """FLOPs of one matrix product from its input shapes (addmm and baddbmm: bias first)."""
    a, b = (shapes[1], shapes[2]) if name in ("aten::addmm", "aten::baddbmm") else shapes[:2]
    batch = a[0] if len(a) == 3 else 1
    return 2 * batch * a[-2] * a[-1] * b[-1]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--script", default="sac_terl.py", help="a file in cleanrl_scripts/")
    parser.add_argument("--updates", type=int, default=400, help="env steps profiled")
    parser.add_argument("--warmup", type=int, default=200, help="update steps before them")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--top", type=int, default=25, help="operations listed")
    args = parser.parse_args(argv)
    if args.updates < 1 or args.warmup < 1:
        parser.error("--updates and --warmup must be positive")
    plain_ms, prof, faults, profiled_ms = run(
        args.script, args.updates, args.warmup, args.batch_size, args.threads
    )
    n = args.updates
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    print(
        f"{args.script} on {ENV_ID}, batch {args.batch_size}, {args.threads} torch thread(s): "
        f"{plain_ms:.2f} ms per env step without the profiler, {profiled_ms:.2f} with it "
        f"({faults:.0f} minor page faults per step); the operations' self CPU time adds up to "
        f"{total / 1e3 / n:.2f} ms per step, {sum(e.count for e in events) / n:.0f} calls\n"
    )
    print("| operation | calls per step | self us per step | share |\n|---|---:|---:|---:|")
    for e in sorted(events, key=lambda e: -e.self_cpu_time_total)[: args.top]:
        share = e.self_cpu_time_total / total
        print(f"| {e.key} | {e.count / n:.1f} | {e.self_cpu_time_total / n:.0f} | {share:.1%} |")
    rows = []
    for e in prof.key_averages(group_by_input_shape=True):
        if e.key in MATMULS:
            shapes = [list(s) for s in e.input_shapes if s]
            per_call = e.self_cpu_time_total / e.count
            rate = matmul_flops(e.key, shapes) / per_call / 1e3
            rows.append((e.self_cpu_time_total / n, e.key, shapes, e.count / n, rate))
    matmul_total = sum(r[0] for r in rows)
    print(
        f"\nMatrix products: {matmul_total / 1e3:.2f} ms per step, "
        f"{matmul_total * n / total:.0%} of the operations' self time\n"
    )
    print("| product | input shapes | calls per step | us per step | GFLOP/s |")
    print("|---|---|---:|---:|---:|")
    for us, name, shapes, calls, rate in sorted(rows, reverse=True):
        print(f"| {name} | {shapes} | {calls:.1f} | {us:.0f} | {rate:.1f} |")


if __name__ == "__main__":
    main()
