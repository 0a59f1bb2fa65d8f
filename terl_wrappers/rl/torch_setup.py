"""Torch's set-up for a run: its seed, CPU threads, denormal floats and device."""

from __future__ import annotations

import os
import time
import warnings

import torch

from terl_wrappers.rl.args import SACArgs


def setup_torch(args: SACArgs) -> torch.device:
    """Seed torch, set its CPU threads, flush denormals; return the device.

    ``--device auto`` picks CUDA when available. Denormal floats (tiny Adam moments and
    activations) make CPU arithmetic several times slower; flushing them to zero costs nothing
    measurable in learning.
    """
    torch.manual_seed(args.seed)
    torch.set_flush_denormal(True)
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    warn_if_cores_are_busy(torch.get_num_threads())
    if args.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {args.device}: CUDA is not available here")
    return device


def cores_busy_at_normal_priority(window: float = 0.2) -> float | None:
    """How many cores other work keeps busy at normal priority, over ``window`` seconds.

    From ``/proc/stat`` (Linux), sampled while this process sleeps: the time spent in user and
    system code, not counting niced processes (a study or sweep at ``nice 19`` takes a core only
    when nothing else wants it). ``None`` where ``/proc/stat`` cannot be read.
    """

    def sample() -> tuple[int, int] | None:
        try:
            with open("/proc/stat", encoding="ascii") as stat:
                fields = [int(x) for x in stat.readline().split()[1:9]]
        except (OSError, ValueError):
            return None
        if len(fields) < 8:
            return None
        user, _nice, system, _idle, _iowait, irq, softirq, steal = fields
        return user + system + irq + softirq + steal, sum(fields)

    before = sample()
    time.sleep(window)
    after = sample()
    if before is None or after is None or after[1] <= before[1]:
        return None
    share = (after[0] - before[0]) / (after[1] - before[1])
    return share * (os.cpu_count() or 1)


def warn_if_cores_are_busy(threads: int, busy: float | None = None) -> bool:
    """Warn when ``threads`` torch threads will share the cores with other work.

    SAC's products are small: each thread waits for the others at every one, so a thread that
    shares its core with another process holds all of them up. On the project's 2-core machine
    2 threads ran 2.1-2.5x slower than 1 beside one or two busy processes of normal priority,
    and 1.3-1.5x faster beside niced ones (benchmarks/results/threads.md).

    Args:
        threads: Torch's CPU threads.
        busy: Cores that other work keeps busy at normal priority; measured
            (:func:`cores_busy_at_normal_priority`) if ``None``.

    Returns:
        Whether it warned.

    Example:
        >>> warn_if_cores_are_busy(1, busy=8.0)  # one thread waits on no other
        False
    """
    cores = os.cpu_count() or 1
    if threads < 2:
        return False
    if busy is None:
        busy = cores_busy_at_normal_priority()
        if busy is None:
            return False
    if busy + threads <= cores + 0.5:
        return False
    warnings.warn(
        f"{threads} torch threads on {cores} cores while other work keeps {busy:.1f} of them "
        "busy: the threads will wait on each other, and the run may be 2x slower or worse "
        "than with --torch-threads 1 (benchmarks/results/threads.md)",
        UserWarning,
        stacklevel=2,
    )
    return True
