"""Training speed of CleanRL's SAC against the project's four scripts, in one run.

Measures env steps per second during the update phase (one env step and one gradient update of
the critics per step, after ``learning_starts``) on dm_control/cheetah-run-v0, batch 256, on the
CPU (or on CUDA: ``--device cuda``), for these contenders, run as subprocesses with the same
``learning_starts`` and total steps:

  * CleanRL 1.2.0's ``sac_continuous_action.py``, downloaded from PyPI at run time (we may not
    commit it; the wheel is cached in ``benchmarks/.cache/``, the script's sha256 is checked) and
    patched in memory for Gymnasium 1.x and DMC's Dict observations by ``CLEANRL_PATCH``: exact
    string replacements, each required to match once; its update code is untouched;
  * ``cleanrl_scripts/sac.py`` and ``cleanrl_scripts/sac_terl.py``, with their own defaults
    (float32 matmuls, as CleanRL);
  * the baselines ``cleanrl_scripts/sac_lzsac.py`` and ``cleanrl_scripts/sac_rpc.py``, whose
    target is a ratio to sac.py (at least 0.6x).

How: every contender writes the scalar ``charts/SPS`` to TensorBoard every 100 env steps
(CleanRL's hard-coded interval; the project scripts get ``--log-every 100``), each at the end of
the loop iteration, after that step's update. Its value is ignored (CleanRL's counts from the
start, random phase included); only the events' ``wall_time`` is used. At TensorBoard step x both
codes have done x - learning_starts updates, so one window of steps fits them all: from the
first log point after learning starts (the first updates, up to 100, are warm-up) to the last
point CleanRL logs (the largest multiple of 100 below learning_starts + steps), and
SPS = (end - start) / (wall_time[end] - wall_time[start]). No evaluation falls inside the window:
CleanRL has none, and the project scripts evaluate (one episode) only after their last log point.
Runs are interleaved (A B C A B C ...) so that machine noise hits all alike; the table reports the
median per contender, the ratios of the medians (sac / CleanRL, sac_terl / CleanRL, the baselines
/ sac.py) against their targets, and the same ratio within each repeat, whose spread shows how
much the machine drifted.

Beside the speed, each contender's arithmetic rate: its matrix-product FLOPs per env step
(``update_flops.flops_per_step()``, counted before the timed runs; a ``--baseline`` tree's
scripts are given this tree's counts) times its env steps per second, in GFLOP/s, and per repeat
that rate over sac.py's in the same repeat. sac_terl.py's goal is at least
``ARITHMETIC_GOAL`` (0.85) of sac.py's rate in every repeat; the line under the table says
whether each repeat met it.

Each keeps its own update schedule: CleanRL updates the actor twice every second step and the
targets every step; the project scripts (the TERL paper's table) once and every second step.
``--threads N`` sets OMP_NUM_THREADS and MKL_NUM_THREADS for all of them (and the scripts'
``--torch-threads``); 0 leaves torch's default.

Run, from the repository root (needs the ``sb3`` extra: CleanRL uses SB3's ReplayBuffer):

    python benchmarks/bench_sac_speed.py [--steps 3000] [--learning-starts 2000] [--repeats 3]
        [--threads 1] [--only sac.py sac_lzsac.py sac_rpc.py] [--baseline TREE]
        [--device cuda] [--results FILE]

``--baseline TREE`` adds the sac.py and sac_terl.py of another tree of the project (say
``git archive <commit> | tar -x -C TREE``), importing that tree's package, to compare two
versions side by side in one run.

The table is printed and appended, with date, machine and command, to
``benchmarks/results/sac_speed.md`` (or ``--results FILE``). CleanRL's script is fetched only
when it runs (``--only`` without it needs no network). The smallest run, e.g.
``--steps 150 --learning-starts 256 --repeats 1 --only sac.py sac_terl.py``, takes seconds.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from update_flops import flops_per_step

ROOT = Path(__file__).resolve().parents[1]
CACHE = ROOT / "benchmarks" / ".cache"
RESULTS = ROOT / "benchmarks" / "results" / "sac_speed.md"
ENV_ID = "dm_control/cheetah-run-v0"
BATCH_SIZE = 256
LOG_EVERY = 100  # CleanRL's hard-coded logging interval, given to the project scripts too
NEVER = str(10**9)  # an eval / checkpoint interval no run reaches
TAG = "charts/SPS"  # logged by all three at the end of a logging iteration

CLEANRL = "CleanRL sac_continuous_action.py"
SAC = "sac.py"
TERL = "sac_terl.py"
ARITHMETIC_GOAL = 0.85
"""sac_terl.py's arithmetic rate (GFLOP/s) over sac.py's, wanted in every repeat."""
CLEANRL_VERSION = "1.2.0"
CLEANRL_WHEEL = f"cleanrl-{CLEANRL_VERSION}-py3-none-any.whl"
CLEANRL_MEMBER = "cleanrl/sac_continuous_action.py"
CLEANRL_SHA256 = "02df7cfef19d728542403718484b75cfc833cafcc1be1dc34c4e8de112b32027"

# The whole patch of CleanRL's script: (old, new), each old string found exactly once.
CLEANRL_PATCH: tuple[tuple[str, str], ...] = (
    # Gymnasium 1.x instead of gym; shimmy registers the dm_control/* ids.
    ("import gym\n", "import gymnasium as gym\nimport shimmy\n\ngym.register_envs(shimmy)\n"),
    # DMC observations are a Dict of float64 arrays: flatten them and cast to float32 (not with
    # DtypeObservation, which breaks when the script later sets the space's dtype to np.float32).
    (
        "        env = gym.make(env_id)\n",
        """\
        env = gym.make(env_id)
        if isinstance(env.observation_space, gym.spaces.Dict):
            env = gym.wrappers.FlattenObservation(env)
        env = gym.wrappers.TransformObservation(
            env,
            lambda obs: obs.astype(np.float32),
            gym.spaces.Box(-np.inf, np.inf, env.observation_space.shape, np.float32),
        )
""",
    ),
    # Gymnasium envs have no seed(); the env is seeded by envs.reset(seed=...) below.
    ("        env.seed(seed)\n", ""),
    # Reset in the same step, so that the final observation is in infos["final_obs"]; the old
    # line is `envs = gym.vector.SyncVectorEnv([make_env(..., run_name)])`.
    (
        "args.capture_video, run_name)])\n",
        "args.capture_video, run_name)],\n"
        "        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,\n"
        "    )\n",
    ),
    ("    obs = envs.reset()\n", "    obs, _ = envs.reset(seed=args.seed)\n"),
    # The 5-tuple step. A time-limit truncation is no terminal state, as SB3's
    # handle_timeout_termination made it from gym's info["TimeLimit.truncated"].
    (
        "        next_obs, rewards, dones, infos = envs.step(actions)\n",
        """\
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)
        dones = terminations
""",
    ),
    # Episode statistics: one dict of arrays, under final_info with same-step autoreset.
    (
        """\
        for info in infos:
            if "episode" in info.keys():
                print(f"global_step={global_step}, episodic_return={info['episode']['r']}")
                writer.add_scalar("charts/episodic_return", info["episode"]["r"], global_step)
                writer.add_scalar("charts/episodic_length", info["episode"]["l"], global_step)
                break
""",
        """\
        if "episode" in infos.get("final_info", {}):
            episode = infos["final_info"]["episode"]
            for idx in np.flatnonzero(infos["final_info"]["_episode"]):
                print(f"global_step={global_step}, episodic_return={episode['r'][idx]}")
                writer.add_scalar("charts/episodic_return", episode["r"][idx], global_step)
                writer.add_scalar("charts/episodic_length", episode["l"][idx], global_step)
                break
""",
    ),
    # The final observation of an ended episode; SB3's ReplayBuffer wants one info dict per env.
    (
        """\
        for idx, d in enumerate(dones):
            if d:
                real_next_obs[idx] = infos[idx]["terminal_observation"]
        rb.add(obs, real_next_obs, actions, rewards, dones, infos)
""",
        """\
        for idx, d in enumerate(terminations | truncations):
            if d:
                real_next_obs[idx] = infos["final_obs"][idx]
        rb.add(obs, real_next_obs, actions, rewards, dones, [{}] * envs.num_envs)
""",
    ),
)


@dataclass(frozen=True)
class Contender:
    """A training script and its command line for ``total`` env steps."""

    name: str
    command: Callable[[int], list[str]]
    target: float | None  # the wanted speed ratio; None for CleanRL itself
    against: str = CLEANRL  # the contender the target ratio is measured against
    env: dict[str, str] = field(default_factory=dict)  # more environment variables
    flops_key: str = "cleanrl"  # its key in update_flops.flops_per_step()


def cleanrl_source() -> str:
    """CleanRL's SAC script, from the cached wheel (downloaded from PyPI the first time)."""
    wheel = CACHE / CLEANRL_WHEEL
    if not wheel.is_file():
        with tempfile.TemporaryDirectory() as tmp:
            pip = [sys.executable, "-m", "pip", "download", "--no-deps", "--python-version"]
            pip += ["3.9", "--only-binary=:all:", f"cleanrl=={CLEANRL_VERSION}", "-d", tmp]
            subprocess.run(pip, check=True)
            CACHE.mkdir(parents=True, exist_ok=True)
            (Path(tmp) / CLEANRL_WHEEL).replace(wheel)
    with zipfile.ZipFile(wheel) as archive:
        source = archive.read(CLEANRL_MEMBER)
    if hashlib.sha256(source).hexdigest() != CLEANRL_SHA256:
        raise RuntimeError(f"{CLEANRL_MEMBER} in {wheel} is not the reviewed file (sha256)")
    return source.decode()


def patch(source: str) -> str:
    """Apply ``CLEANRL_PATCH``; fail unless every old string matches exactly once."""
    for old, new in CLEANRL_PATCH:
        if (count := source.count(old)) != 1:
            raise RuntimeError(f"CleanRL patch: {old!r} matches {count} times, not once")
        source = source.replace(old, new)
    return source


def contenders(
    cleanrl_script: Path,
    learning_starts: int,
    threads: int,
    baseline: Path | None = None,
    device: str = "cpu",
) -> list[Contender]:
    """Every contender, each run in its own working directory (where it writes its logs).

    ``baseline``: another tree of the project (``git archive`` of an older commit) whose
    sac.py and sac_terl.py run beside this tree's, importing that tree's package.
    """
    common = ["--env-id", ENV_ID, "--learning-starts", str(learning_starts)]
    common += ["--batch-size", str(BATCH_SIZE)]

    def cleanrl(total: int) -> list[str]:
        script = [sys.executable, str(cleanrl_script)]
        cuda = "True" if device == "cuda" else "False"
        return [*script, *common, f"--total-timesteps={total}", "--cuda", cuda]

    def project(name: str, tree: Path = ROOT) -> Callable[[int], list[str]]:
        script = [sys.executable, str(tree / "cleanrl_scripts" / f"{name}.py")]
        flags = ["--eval-every", NEVER, "--eval-episodes", "1"]
        flags += ["--checkpoint-every", NEVER]
        flags += ["--log-every", str(LOG_EVERY), "--output-dir", ".", "--run-name", "run"]
        flags += ["--no-progress", "--device", device, "--torch-threads", str(threads)]

        def command(total: int) -> list[str]:
            return [*script, *common, f"--total-timesteps={total}", *flags]

        return command

    runs = [
        Contender(CLEANRL, cleanrl, None),
        Contender(SAC, project("sac"), 2.0, flops_key=SAC),
        Contender(TERL, project("sac_terl"), 1.5, flops_key=TERL),
        Contender("sac_lzsac.py", project("sac_lzsac"), 0.6, against=SAC, flops_key="sac_lzsac.py"),
        Contender("sac_rpc.py", project("sac_rpc"), 0.6, against=SAC, flops_key="sac_rpc.py"),
    ]
    if baseline is not None:
        # PYTHONPATH comes before the editable install: the scripts import the baseline's code.
        imports = {"PYTHONPATH": str(baseline)}
        for name in ("sac", "sac_terl"):
            runs.append(
                Contender(
                    f"{name}.py ({baseline.name})",
                    project(name, baseline),
                    None,
                    env=imports,
                    flops_key=f"{name}.py",  # this tree's count: the same algorithm
                )
            )
    return runs


def window(learning_starts: int, steps: int) -> tuple[int, int]:
    """The TensorBoard steps that bound the measurement (see the module docstring)."""
    start = (learning_starts // LOG_EVERY + 1) * LOG_EVERY
    end = (learning_starts + steps - 1) // LOG_EVERY * LOG_EVERY
    if end <= start:
        raise SystemExit(f"--steps {steps}: fewer than two log points after learning starts")
    return start, end


def run_once(contender: Contender, total: int, span: tuple[int, int], env: dict[str, str]) -> float:
    """Train in a fresh folder; return env steps per second over ``span``."""
    with tempfile.TemporaryDirectory(prefix="bench_sac_speed_") as tmp:
        run_dir = Path(tmp)
        log = run_dir / "output.log"
        with log.open("w") as out:
            done = subprocess.run(
                contender.command(total),
                cwd=run_dir,
                env={**env, **contender.env},
                stdout=out,
                stderr=out,
            )
        if done.returncode:
            sys.exit(f"{contender.name} failed:\n{log.read_text()[-4000:]}")
        (events,) = run_dir.rglob("events.out.tfevents.*")
        accumulator = EventAccumulator(str(events.parent), size_guidance={"scalars": 0})
        accumulator.Reload()
        wall = {event.step: event.wall_time for event in accumulator.Scalars(TAG)}
    start, end = span
    return (end - start) / (wall[end] - wall[start])


def table(runs: list[Contender], sps: dict[str, list[float]], flops: dict[str, float]) -> str:
    """Markdown: per contender its median SPS, its ratios to CleanRL's and sac.py's, its target,
    and its arithmetic rate (``flops`` per env step times SPS), with the goal's verdict below."""
    medians = {name: statistics.median(values) for name, values in sps.items()}
    by_name = {contender.name: contender for contender in runs}
    # GFLOP/s of every repeat: FLOPs per env step times that repeat's env steps per second.
    rates = {
        name: [flops[by_name[name].flops_key] * value / 1e9 for value in values]
        for name, values in sps.items()
    }

    def ratio(name: str, against: str) -> str:
        return f"{medians[name] / medians[against]:.2f}x" if against in medians else "-"

    def paired(mine: list[float], theirs: list[float]) -> str:
        # Runs of one repeat ran next to each other, so these pairs share the machine's mood.
        return ", ".join(f"{a / b:.2f}" for a, b in zip(mine, theirs, strict=True))

    lines = [
        "| contender | median SPS | runs | vs CleanRL | vs sac.py | target | per-repeat ratios "
        "| GFLOP per env step | median GFLOP/s | GFLOP/s per repeat "
        "| GFLOP/s vs sac.py per repeat |",
        "|---|---:|---|---:|---:|---|---|---:|---:|---|---|",
    ]
    for contender in runs:
        name, target, against = contender.name, contender.target, contender.against
        verdict, per_repeat = "-", "-"
        if target is not None and against in medians:
            met = medians[name] / medians[against] >= target
            short = "CleanRL" if against == CLEANRL else against
            verdict = f"{target:.1f}x {short} ({'met' if met else 'missed'})"
            per_repeat = paired(sps[name], sps[against])
        values = ", ".join(f"{value:.1f}" for value in sps[name])
        per_step = flops[contender.flops_key] / 1e9
        rate_values = ", ".join(f"{value:.1f}" for value in rates[name])
        versus_sac = paired(rates[name], rates[SAC]) if SAC in rates and name != SAC else "-"
        lines.append(
            f"| {name} | {medians[name]:.1f} | {values} | {ratio(name, CLEANRL)} | "
            f"{ratio(name, SAC)} | {verdict} | {per_repeat} | {per_step:.3f} | "
            f"{per_step * medians[name]:.1f} | {rate_values} | {versus_sac} |"
        )
    if SAC in rates and TERL in rates:
        terl_ratios = [a / b for a, b in zip(rates[TERL], rates[SAC], strict=True)]
        missed = [i + 1 for i, value in enumerate(terl_ratios) if value < ARITHMETIC_GOAL]
        verdict = (
            "met in every repeat"
            if not missed
            else f"missed in repeat{'s' if len(missed) > 1 else ''} "
            + ", ".join(str(i) for i in missed)
        )
        lines.append(
            f"\n{TERL}'s arithmetic rate over {SAC}'s, per repeat: "
            f"{', '.join(f'{value:.2f}' for value in terl_ratios)} "
            f"(goal: at least {ARITHMETIC_GOAL} in every repeat; {verdict})."
        )
    return "\n".join(lines)


def device_name(device: str) -> str:
    if device == "cuda":
        return f"CUDA ({torch.cuda.get_device_name(0)})"
    return "the CPU"


def cpu_model() -> str:
    cpuinfo = Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.is_file() else []
    names = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    return names[0] if names else "unknown CPU"


def report(body: str, args: argparse.Namespace, span: tuple[int, int]) -> str:
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    threads = args.threads or f"{torch.get_num_threads()} (torch's default)"
    return (
        f"## {now}\n\n"
        f"- Machine: {len(os.sched_getaffinity(0))} CPU cores (`nproc`), `{cpu_model()}`, "
        f"load average {os.getloadavg()[0]:.2f} at the start\n"
        f"- torch {torch.__version__} on {device_name(args.device)}, torch threads: {threads}\n"
        f"- {ENV_ID}, batch {BATCH_SIZE}, learning_starts {args.learning_starts}, "
        f"{args.steps} update steps per run, SPS over TensorBoard steps {span[0]}..{span[1]}, "
        f"median of {args.repeats} interleaved repeats\n"
        f"- GFLOP per env step: matrix products counted by `update_flops.flops_per_step()` "
        f"(CleanRL: its schedule rebuilt with its shapes); GFLOP/s = that times SPS\n"
        f"- Command: `{shlex.join(['python', *sys.argv])}`\n\n"
        f"{body}\n"
    )


def append_results(text: str, results: Path = RESULTS) -> None:
    if not results.is_file():
        results.parent.mkdir(parents=True, exist_ok=True)
        results.write_text(
            "# SAC training speed against CleanRL\n\n"
            "Appended by `benchmarks/bench_sac_speed.py` (its docstring says what is measured).\n"
        )
    with results.open("a") as out:
        out.write(f"\n{text}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000, help="update steps per run")
    parser.add_argument("--learning-starts", type=int, default=2000, help="random-action steps")
    parser.add_argument("--repeats", type=int, default=3, help="runs per contender")
    parser.add_argument("--threads", type=int, default=1, help="torch threads; 0: torch default")
    parser.add_argument(
        "--only",
        nargs="+",
        metavar="NAME",
        help="run only these contenders (names as in the table, e.g. sac.py sac_rpc.py)",
    )
    parser.add_argument(
        "--baseline",
        type=Path,
        metavar="TREE",
        help="also run sac.py and sac_terl.py of this tree of the project (e.g. the git archive "
        "of an older commit), to compare two versions in one run",
    )
    parser.add_argument(
        "--device",
        choices=("cpu", "cuda"),
        default="cpu",
        help="where every contender trains (CleanRL's --cuda, the scripts' --device)",
    )
    parser.add_argument(
        "--results",
        type=Path,
        default=RESULTS,
        metavar="FILE",
        help=f"the Markdown file the report is appended to (default {RESULTS.relative_to(ROOT)})",
    )
    args = parser.parse_args()
    if args.device == "cuda" and not torch.cuda.is_available():
        parser.error("--device cuda: no CUDA device here")
    if args.learning_starts < BATCH_SIZE:
        parser.error(f"--learning-starts must be at least the batch size {BATCH_SIZE}")
    span = window(args.learning_starts, args.steps)
    env = dict(os.environ)
    if args.threads:
        env.update(OMP_NUM_THREADS=str(args.threads), MKL_NUM_THREADS=str(args.threads))

    with tempfile.TemporaryDirectory(prefix="bench_sac_speed_cleanrl_") as tmp:
        script = Path(tmp) / "sac_continuous_action.py"
        baseline = args.baseline.resolve() if args.baseline is not None else None
        runs = contenders(script, args.learning_starts, args.threads, baseline, args.device)
        if args.only:
            unknown = set(args.only) - {contender.name for contender in runs}
            if unknown:
                parser.error(f"--only: unknown contenders {sorted(unknown)}")
            runs = [contender for contender in runs if contender.name in args.only]
        if any(contender.name == CLEANRL for contender in runs):
            script.write_text(patch(cleanrl_source()))
        # The arithmetic of one env step of each script (and of CleanRL's schedule), counted
        # in this process before any timing, from short real runs of the scripts' own loops.
        scripts = sorted({c.flops_key for c in runs} - {"cleanrl"}) or [SAC]
        flops = flops_per_step(ENV_ID, scripts)
        sps: dict[str, list[float]] = {contender.name: [] for contender in runs}
        total = args.learning_starts + args.steps
        for repeat in range(args.repeats):
            for contender in runs:
                sps[contender.name].append(run_once(contender, total, span, env))
                print(
                    f"repeat {repeat + 1}/{args.repeats}: {contender.name} "
                    f"{sps[contender.name][-1]:.1f} SPS",
                    flush=True,
                )

    text = report(table(runs, sps, flops), args, span)
    print(f"\n{text}")
    append_results(text, args.results)


if __name__ == "__main__":
    main()
