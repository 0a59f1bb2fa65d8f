"""Per-step overhead of TrajectoryEntropyWrapper against the bare env, side by side in one run.

Measures, on one task (default dm_control/cheetah-run-v0) with default wrapper settings:
  * inference overhead: frozen wrapper vs bare env, the two stepped in alternation with the same
    random actions; median per-step time of each, overhead = difference of the medians;
  * the frozen wrappers' float32 ``log q`` against the same model in float64, on the same
    transitions (largest error, as a fraction of ``max(|log q|, 1 nat)``);
  * inference + amortized online training: unfrozen wrapper past ``learning_starts``, mean
    per-step time minus the bare env's mean;
  * that the defaults learn: the predictor's NLL on held-out transitions before and after.

``--baseline REF`` measures the wrapper of git commit REF in the same loops, in alternation with
this tree's: its ``terl_wrappers`` package is archived into a temporary folder and imported as
``terl_wrappers_baseline``. The two frozen wrappers, seeded alike, see the same transitions, and
their ``log q`` are compared step by step.

Run: ``python benchmarks/bench_wrapper_overhead.py [--env-id ID] [--steps N] [--baseline REF]``;
in seconds: ``--env-id Pendulum-v1 --steps 200 --learning-starts 100 --heldout 50``.
"""

from __future__ import annotations

import argparse
import copy
import importlib
import io
import platform
import re
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from terl_wrappers import TrajectoryEntropyWrapper, make_env
from terl_wrappers.spaces import ActionNormalizer, ObservationFlattener

REPO = Path(__file__).resolve().parents[1]
BLOCK = 100  # steps per block of the training measurement


def load_baseline(ref: str, folder: Path) -> tuple[type, str]:
    """The TrajectoryEntropyWrapper class of commit ``ref`` (imported from ``folder``), its hash."""
    commit = subprocess.run(
        ["git", "-C", str(REPO), "rev-parse", "--verify", f"{ref}^{{commit}}"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    archive = subprocess.run(
        ["git", "-C", str(REPO), "archive", commit, "terl_wrappers"],
        capture_output=True,
        check=True,
    ).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(folder, filter="data")
    package = folder / "terl_wrappers_baseline"
    (folder / "terl_wrappers").rename(package)
    for path in package.rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        path.write_text(re.sub(r"\bterl_wrappers\b", package.name, text), encoding="utf-8")
    sys.path.insert(0, str(folder))
    module = importlib.import_module(f"{package.name}.wrappers.trajectory_entropy")
    return module.TrajectoryEntropyWrapper, commit


def collect(env, steps: int, rng: np.random.Generator) -> list[tuple[np.ndarray, ...]]:
    """Random-action transitions (flat obs, normalized action, next obs, previous action)."""
    scale = ActionNormalizer(env.action_space)
    out, (obs, _) = [], env.reset(seed=123)
    prev = np.zeros(scale.dim, np.float32)
    for _ in range(steps):
        action = rng.uniform(-1, 1, scale.dim).astype(np.float32)
        next_obs, _, terminated, truncated, _ = env.step(scale.to_env(action))
        out.append((obs, action, next_obs, prev))
        obs, prev = next_obs, action
        if terminated or truncated:
            (obs, _), prev = env.reset(), np.zeros_like(prev)
    return out


def heldout_nll(wrapper, transitions) -> float:
    batch = (torch.as_tensor(np.stack(c)) for c in zip(*transitions, strict=True))
    with torch.no_grad():
        return wrapper.model.loss(*batch).item()


def step(env, action):
    """One step, resetting at the end of an episode: the step's observation and info, and the
    reset's observation (``None`` while the episode goes on)."""
    obs, _, terminated, truncated, info = env.step(action)
    first = env.reset()[0] if terminated or truncated else None
    return obs, info, first


def measure_frozen(env_id: str, classes: list[type], steps: int, rng: np.random.Generator):
    """Per-step times of the bare env and of each frozen wrapper, each wrapper's log q, and
    the reference log q of the last wrapper's transitions in float64 (:func:`float64_log_q`)."""
    bare = make_env(env_id, record_statistics=False)
    scale = ActionNormalizer(bare.action_space)
    envs = [bare]
    for cls in classes:
        wrapper = cls(make_env(env_id, record_statistics=False), seed=0)
        wrapper.freeze()
        envs.append(wrapper)
    flatten = ObservationFlattener(bare.observation_space)
    first = [env.reset(seed=0)[0] for env in envs][-1]
    # The last wrapper's transitions, which the wrappers all see (seeded alike, same actions).
    transitions, flat, prev = [], flatten(first), np.zeros(scale.dim)
    times = [[] for _ in envs]
    log_q = [[] for _ in classes]
    for i in range(steps):
        action = scale.to_env(rng.uniform(-1, 1, scale.dim))
        for k in np.roll(np.arange(len(envs)), i):  # no env always right after the same one
            start = time.perf_counter()
            obs, info, first = step(envs[k], action)
            times[k].append(time.perf_counter() - start)
            if k > 0:
                log_q[k - 1].append(info["terl_log_q"])
            if k == len(envs) - 1:
                next_obs, next_first = obs, first
        normalized, next_flat = scale(action), flatten(next_obs)
        transitions.append((flat, normalized, next_flat, prev))
        flat, prev = next_flat, normalized
        if next_first is not None:
            flat, prev = flatten(next_first), np.zeros(scale.dim)
    reference = float64_log_q(envs[-1].model, transitions)
    return [np.median(t) * 1e6 for t in times], [np.array(q) for q in log_q], reference


def float64_log_q(model, transitions) -> np.ndarray:
    """``log q`` of the transitions by a float64 copy of ``model``: the value that float32
    arithmetic approximates."""
    exact = copy.deepcopy(model).double()
    columns = zip(*transitions, strict=True)
    batch = (torch.as_tensor(np.stack(c), dtype=torch.float64) for c in columns)
    with torch.no_grad():
        return exact.log_prob(*batch).numpy()


def measure_training(env_id, classes, steps, learning_starts, heldout, rng):
    """Mean per-step time of each training wrapper past learning_starts, minus the bare env's."""
    bare = make_env(env_id, record_statistics=False)
    scale = ActionNormalizer(bare.action_space)
    settings = {} if learning_starts is None else {"learning_starts": learning_starts}
    wrappers = [
        cls(make_env(env_id, record_statistics=False), seed=0, **settings) for cls in classes
    ]
    nll_before = [heldout_nll(w, heldout) for w in wrappers]
    # The same warm-up actions for every wrapper: seeded alike, they train on the same data.
    warmup = rng.uniform(-1, 1, (wrappers[0].trainer.training.learning_starts, scale.dim))
    for wrapper in wrappers:
        wrapper.reset(seed=0)
        for action in warmup:
            step(wrapper, scale.to_env(action))
    bare.reset(seed=0)
    updates_before = [w.trainer.num_updates for w in wrappers]
    envs = [bare, *wrappers]
    spent = [0.0] * len(envs)
    # Alternate blocks of BLOCK steps so that machine noise hits all alike.
    for i in range(steps // BLOCK):
        actions = [scale.to_env(a) for a in rng.uniform(-1, 1, (BLOCK, scale.dim))]
        for k in np.roll(np.arange(len(envs)), i):
            start = time.perf_counter()
            for action in actions:
                step(envs[k], action)
            spent[k] += time.perf_counter() - start
    measured = (steps // BLOCK) * BLOCK
    return {
        "steps": measured,
        "ms": [(s - spent[0]) / measured * 1e3 for s in spent[1:]],
        "updates": [
            w.trainer.num_updates - u for w, u in zip(wrappers, updates_before, strict=True)
        ],
        "nll": [(b, heldout_nll(w, heldout)) for w, b in zip(wrappers, nll_before, strict=True)],
        "learning_starts": wrappers[0].trainer.training.learning_starts,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="dm_control/cheetah-run-v0")
    parser.add_argument("--steps", type=int, default=5000, help="steps per measurement")
    parser.add_argument(
        "--learning-starts", type=int, default=None, help="the wrapper's (default: its default)"
    )
    parser.add_argument("--heldout", type=int, default=2000, help="held-out transitions for NLL")
    parser.add_argument("--torch-threads", type=int, default=None, help="default: torch's")
    parser.add_argument("--baseline", metavar="REF", help="also measure commit REF's wrapper")
    args = parser.parse_args(argv)
    if args.steps < BLOCK:
        parser.error(f"--steps must be at least {BLOCK} (the training measurement's block)")
    if args.torch_threads is not None:
        torch.set_num_threads(args.torch_threads)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory(prefix="terl-baseline-") as folder:
        classes, columns = [TrajectoryEntropyWrapper], ["this tree"]
        if args.baseline is not None:
            baseline, commit = load_baseline(args.baseline, Path(folder))
            classes, columns = [baseline, *classes], [f"baseline {commit[:10]}", *columns]
        bare_us, log_q, reference = measure_frozen(args.env_id, classes, args.steps, rng)
        heldout = collect(make_env(args.env_id, record_statistics=False), args.heldout, rng)
        trained = measure_training(
            args.env_id, classes, args.steps, args.learning_starts, heldout, rng
        )

    def row(name: str, values: list[str], target: str = "") -> None:
        print(f"| {name} | {' | '.join(values)} | {target} |")

    print(f"# TERL wrapper overhead on {args.env_id}")
    print(
        f"machine: {platform.processor() or platform.machine()}, torch threads "
        f"{torch.get_num_threads()}, torch {torch.__version__}, numpy {np.__version__}"
    )
    print(f"| measurement | {' | '.join(columns)} | target |")
    print(f"|---|{'---|' * len(columns)}---|")
    bare, frozen = bare_us[0], bare_us[1:]
    row("bare env step, median", [f"{bare:.1f} us"] * len(columns))
    row("frozen wrapper step, median", [f"{t:.1f} us" for t in frozen])
    row("inference overhead, median", [f"{t - bare:.1f} us/step" for t in frozen], "<= 60 us")
    # Relative to max(|log q|, 1 nat): near zero a relative error says nothing.
    errors = [np.abs(q - reference) / np.maximum(np.abs(reference), 1.0) for q in log_q]
    row(
        "frozen log q vs float64, max error",
        [f"{e[np.isfinite(e)].max(initial=0):.1e} of max(abs(log q), 1)" for e in errors],
    )
    if args.baseline is not None:
        old, new = log_q
        both = np.isfinite(old) & np.isfinite(new)
        rel = np.abs(new - old)[both] / np.maximum(np.abs(old[both]), 1.0)
        same = int(np.sum(old[both] == new[both]))
        diff = f"max diff {rel.max(initial=0):.1e} of max(abs(log q), 1)"
        row("frozen log q, this tree vs baseline", ["", f"{same}/{both.sum()} identical, {diff}"])
    ms = [f"{t:.3f} ms/step" for t in trained["ms"]]
    row("inference + amortized training, mean", ms, "<= 1.5 ms")
    steps = trained["steps"]
    row(
        "updates during the training measurement",
        [f"{u} over {steps} steps" for u in trained["updates"]],
    )
    total = trained["learning_starts"] + steps
    nll = [f"{b:.2f} -> {a:.2f} nats" for b, a in trained["nll"]]
    row(f"held-out NLL before -> after {total} steps", nll, "falls")


if __name__ == "__main__":
    main()
