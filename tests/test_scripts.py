"""The CleanRL-style scripts: real updates, outputs, resume after a forced kill, learning."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import imageio
import numpy as np
import pytest
import torch
import tyro
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from terl_wrappers.envs import make_env
from terl_wrappers.rl import load_policy

SCRIPTS = Path(__file__).resolve().parents[1] / "cleanrl_scripts"


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(f"script_{name}", SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve the Args' annotations through it
    spec.loader.exec_module(module)
    return module


def tiny_args(output_dir: Path, **overrides) -> dict:
    """A run that starts learning at step 256 and ends at 400: 144 real updates."""
    args = dict(
        env_id="dm_control/cheetah-run-v0",
        total_timesteps=400,
        learning_starts=256,
        batch_size=64,
        max_episode_steps=100,
        eval_every=400,
        eval_episodes=2,
        checkpoint_every=200,
        log_every=50,
        output_dir=str(output_dir),
        progress=False,
        torch_threads=1,
    )
    args.update(overrides)
    return args


def scalars(run_dir: Path) -> dict[str, list[float]]:
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0}).Reload()
    return {tag: [e.value for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


SCRIPT_NAMES = ["sac", "sac_terl", "sac_lzsac", "sac_rpc"]
ACTOR_INPUT = {"sac": 17, "sac_terl": 30, "sac_lzsac": 17, "sac_rpc": 10}  # cheetah: s or z


@pytest.mark.parametrize("name", SCRIPT_NAMES)
def test_script_trains_with_real_updates_and_writes_its_outputs(tmp_path, name):
    script = load_script(name)
    summary = script.main(script.Args(**tiny_args(tmp_path)))
    run_dir = tmp_path / f"cheetah-run__{name}__seed1"
    assert json.loads((run_dir / "summary.json").read_text()) == summary
    assert np.isfinite(summary["eval_return_mean"])

    logged = scalars(run_dir)
    assert len(logged["losses/critic_loss"]) == 3  # steps 300, 350, 400: updates began at 257
    assert all(np.isfinite(logged["losses/actor_loss"]))
    assert logged["charts/SPS"][-1] > 0
    assert len(logged["eval/return"]) == 1
    assert len(logged["charts/episodic_return"]) == 4
    if name == "sac_terl":  # statistics are computed when logged, from the same step's tensors
        bits, log_q = np.array(logged["terl/bits_per_step"]), np.array(logged["terl/log_q"])
        np.testing.assert_allclose(bits, -log_q / np.log(2), rtol=1e-5)

    policy, meta = load_policy(run_dir / "model.pt")
    assert meta["algorithm"] == name
    # The trained actor differs from its initialization under the same seed: updates happened.
    torch.manual_seed(1)
    fresh = script.SquashedGaussianActor(ACTOR_INPUT[name], 6, **_layers(name))
    assert not torch.equal(fresh.net[0].weight, policy.actor.net[0].weight)

    traj = np.load(run_dir / "eval_trajectories.npz")
    assert traj["states"].shape == (200, 17) and traj["actions"].shape == (200, 6)
    assert list(traj["lengths"]) == [100, 100]
    np.testing.assert_allclose(traj["returns"].sum(), traj["rewards"].sum(), rtol=1e-4)

    if name == "sac_terl":
        assert summary["alpha"] == pytest.approx(1e-5, rel=1e-6)  # the paper's alpha on cheetah-run
        assert np.isfinite(summary["eval_bits_per_step"])
        assert all(np.isfinite(logged["terl/bits_per_step"]))
        # The predictor learned something: the bits of the replayed actions fell.
        bits = logged["terl/bits_per_step"]
        assert bits[-1] < bits[0]
    if name == "sac_lzsac":
        # Random 6-D actions add bytes to an lz4-compressed history: the bonus is negative.
        assert all(b < 0 for b in logged["lz/bonus"])
        assert all(3 <= length <= 49 for length in logged["lz/history_length"])
    if name == "sac_rpc":
        assert all(kl > 0 for kl in logged["rpc/kl"])
        assert summary["lambda"] > 0
        # The deterministic policy acts on the encoder's mean: the same action twice.
        obs = traj["states"][0]
        np.testing.assert_array_equal(policy.act(obs), policy.act(obs))


def _layers(name: str) -> dict:
    return {"hidden_layers": 0} if name == "sac_rpc" else {}


@pytest.mark.parametrize(("budget", "lambda_init", "direction"), [(0.0, 1e-6, 1), (50.0, 1.0, -1)])
def test_rpc_lambda_moves_toward_its_kl_budget(tmp_path, budget, lambda_init, direction):
    script = load_script("sac_rpc")
    # The KL is always above 0 nats and far below 50 at the start: lambda rises, or falls
    # (from 1: RPC's initial 1e-6 is also its lower clip).
    args = tiny_args(tmp_path, total_timesteps=330, log_every=10)
    script.main(script.Args(**args, kl_budget=budget, lambda_init=lambda_init, lambda_lr=1e-2))
    lam = scalars(tmp_path / "cheetah-run__sac_rpc__seed1")["rpc/lambda"]
    assert len(lam) >= 5
    steps = np.diff(np.log(lam))
    assert (direction * steps > 0).all(), lam


def test_terl_autotuned_alpha_moves_toward_its_bit_budget(tmp_path):
    script = load_script("sac_terl")
    # Random actions cost far more than -30 bits per step, so alpha must grow.
    summary = script.main(
        script.Args(
            **tiny_args(tmp_path),
            alpha=1e-4,
            autotune_alpha=True,
            target_bits=-30.0,
            alpha_lr=1e-2,
        )
    )
    assert summary["alpha"] > 1e-4
    logged = scalars(tmp_path / "cheetah-run__sac_terl__seed1")
    assert logged["terl/alpha"] == sorted(logged["terl/alpha"])


def test_terl_literal_actor_objective_runs(tmp_path):
    script = load_script("sac_terl")
    summary = script.main(script.Args(**tiny_args(tmp_path), actor_objective="literal"))
    assert np.isfinite(summary["eval_return_mean"])


def wandb_offline_records(run_file: Path) -> list:
    """The protobuf records of an offline W&B run file (``run-<id>.wandb``).

    The file is a LevelDB log: a 7-byte header, then 32 KiB blocks of chunks, each with a
    7-byte header (CRC, length, type: 1 full, 2 first, 3 middle, 4 last) and zero padding. A
    killed run's file ends where W&B stopped writing: a record cut short there is left out.
    """
    from wandb.proto import wandb_internal_pb2

    data = run_file.read_bytes()
    assert data[:4] == b":W&B"
    block, position, chunks, records = 32768, 7, [], []
    while position + 7 <= len(data):
        left = block - position % block
        _, length, kind = struct.unpack("<IHB", data[position : position + 7])
        if left < 7 or (kind == 0 and length == 0):  # a block's padding
            position += left
            continue
        if position + 7 + length > len(data):
            break
        chunks.append(data[position + 7 : position + 7 + length])
        position += 7 + length
        if kind in (1, 4):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(b"".join(chunks))
            records.append(record)
            chunks = []
    return records


@pytest.mark.requires("track")
def test_track_syncs_the_scalars_and_arguments_to_an_offline_wandb_run(tmp_path):
    args = tiny_args(tmp_path)
    flags = [f"--{k.replace('_', '-')}={v}" for k, v in args.items() if k != "progress"]
    scratch = {f"WANDB_{name}_DIR": str(tmp_path / "wandb-home") for name in ("CONFIG", "CACHE")}
    env = {**os.environ, **scratch, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    command = [sys.executable, str(SCRIPTS / "sac_terl.py"), *flags, "--no-progress", "--track"]
    subprocess.run(command, env=env, check=True, capture_output=True, timeout=600)

    run_dir = tmp_path / "cheetah-run__sac_terl__seed1"
    (run_file,) = (tmp_path / "wandb").glob("offline-run-*/run-*.wandb")
    assert run_file.stem == f"run-{(run_dir / 'wandb_id').read_text()}"
    config, history = {}, {}
    for record in wandb_offline_records(run_file):
        kind = record.WhichOneof("record_type")
        if kind in ("run", "config"):
            updates = record.run.config.update if kind == "run" else record.config.update
            config.update({item.key: json.loads(item.value_json) for item in updates})
        if kind == "history":
            items = record.history.item  # keys with a "/" come as nested keys
            row = {i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in items}
            for tag, value in row.items() if "global_step" in row else ():
                history.setdefault(tag, {})[row["global_step"]] = value
    assert config["env_id"] == "dm_control/cheetah-run-v0" and config["track"] is True
    assert config["total_timesteps"] == 400 and config["alpha"] is None  # the paper's, by task
    logged = EventAccumulator(str(run_dir), size_guidance={"scalars": 0}).Reload()
    for tag in ("losses/critic_loss", "terl/bits_per_step", "eval/return"):
        tensorboard = {event.step: event.value for event in logged.Scalars(tag)}
        assert history[tag].keys() == tensorboard.keys()
        np.testing.assert_allclose(list(history[tag].values()), list(tensorboard.values()))


def offline_wandb_history(wandb_dir: Path, run_id: str) -> dict[str, dict[int, list[float]]]:
    """Tag -> step -> values, over the history rows of all offline W&B folders of ``run_id``
    (one per process that ran the run)."""
    history = {}
    for run_file in sorted(wandb_dir.glob(f"offline-run-*-{run_id}/run-{run_id}.wandb")):
        for record in wandb_offline_records(run_file):
            if record.WhichOneof("record_type") != "history":
                continue
            items = record.history.item  # keys with a "/" come as nested keys
            row = {i.key or "/".join(i.nested_key): json.loads(i.value_json) for i in items}
            assert row["_step"] == row["global_step"]  # W&B's step is the env step
            for tag, value in row.items():
                if not tag.startswith("_") and tag != "global_step":
                    history.setdefault(tag, {}).setdefault(row["global_step"], []).append(value)
    return history


def last_logged_step(run_dir: Path) -> int:
    """The last step of a scalar in the TensorBoard files of ``run_dir`` (-1 for none)."""
    acc = EventAccumulator(str(run_dir), size_guidance={"scalars": 0}).Reload()
    return max((e.step for tag in acc.Tags()["scalars"] for e in acc.Scalars(tag)), default=-1)


def kill_after_a_checkpoint(process: subprocess.Popen, run_dir: Path, since: int) -> int:
    """SIGKILL ``process`` once it has written a checkpoint after step ``since`` and logged
    scalars after it; return the checkpoint's step."""
    checkpoint = run_dir / "checkpoint.pt"

    def checkpoint_step() -> int:
        return torch.load(checkpoint, weights_only=False)["step"] if checkpoint.exists() else -1

    deadline = time.monotonic() + 600
    while process.poll() is None and time.monotonic() < deadline:
        if since < checkpoint_step() < last_logged_step(run_dir):
            break
        time.sleep(0.1)
    process.send_signal(signal.SIGKILL)
    process.wait()
    assert process.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    step = checkpoint_step()
    assert since < step < last_logged_step(run_dir)  # TensorBoard has steps after it
    return step


@pytest.mark.requires("track")
def test_track_after_forced_kills_and_resumes_holds_each_tensorboard_scalar_once(tmp_path):
    # Checkpoints at steps 300, 600 and 900 (episodes of 100 steps); a row every 5 steps, so
    # that W&B writes some of them to disk before a kill.
    args = tiny_args(tmp_path, total_timesteps=1000, checkpoint_every=300, log_every=5)
    scratch = {f"WANDB_{name}_DIR": str(tmp_path / "wandb-home") for name in ("CONFIG", "CACHE")}
    env = {**os.environ, **scratch, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    command = [sys.executable, str(SCRIPTS / "sac.py"), *cli(args), "--track", "--run-name", "r"]
    run_dir = tmp_path / "r"
    # Killed after a checkpoint and some steps more, resumed; killed again after a later
    # checkpoint, resumed again to the end.
    first = kill_after_a_checkpoint(subprocess.Popen(command, env=env), run_dir, since=0)
    resumed = subprocess.Popen([*command, "--resume"], env=env)
    kill_after_a_checkpoint(resumed, run_dir, since=first)
    subprocess.run([*command, "--resume"], env=env, check=True, capture_output=True, timeout=600)

    run_id = (run_dir / "wandb_id").read_text()
    assert len(list((tmp_path / "wandb").glob(f"offline-run-*-{run_id}"))) == 3
    wandb_history = offline_wandb_history(tmp_path / "wandb", run_id)
    logged = EventAccumulator(str(run_dir), size_guidance={"scalars": 0}).Reload()
    assert sorted(wandb_history) == sorted(logged.Tags()["scalars"])
    for tag, steps in wandb_history.items():
        tensorboard = {event.step: [event.value] for event in logged.Scalars(tag)}
        assert steps == tensorboard, tag  # each (tag, step) once, with TensorBoard's value
    assert len(wandb_history["charts/episodic_return"]) == 10
    assert max(wandb_history["charts/SPS"]) == 1000


def test_track_without_wandb_fails_before_the_run_starts(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb fails, as if not installed
    script = load_script("sac")
    with pytest.raises(ModuleNotFoundError, match=r"terl-wrappers\[track\]"):
        script.main(script.Args(**tiny_args(tmp_path), track=True))
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("name", SCRIPT_NAMES)
def test_every_script_takes_the_tracking_and_video_flags(name):
    flags = ["--track", "--wandb-project-name", "p", "--wandb-entity", "e", "--capture-video"]
    args = tyro.cli(load_script(name).Args, args=[*flags, "--capture-video-every", "3"])
    assert (args.track, args.wandb_project_name, args.wandb_entity) == (True, "p", "e")
    assert args.capture_video and args.capture_video_every == 3


def test_capture_video_records_training_episodes_and_changes_nothing_learned(tmp_path):
    script = load_script("sac")
    plain = script.main(script.Args(**tiny_args(tmp_path / "plain")))
    args = tiny_args(tmp_path / "video")
    recorded = script.main(script.Args(**args, capture_video=True, capture_video_every=2))
    assert recorded == plain  # rendering reads the physics, it does not change it
    policies = [
        load_policy(tmp_path / run / "cheetah-run__sac__seed1" / "model.pt")[0]
        for run in ("plain", "video")
    ]
    for trained, again in zip(*(p.state_dict().values() for p in policies), strict=True):
        assert torch.equal(trained, again)

    # 4 episodes of 100 steps: 0 and 2 recorded, each from its first frame on.
    videos = tmp_path / "video" / "cheetah-run__sac__seed1" / "videos"
    assert sorted(v.name for v in videos.iterdir()) == [
        "train-episode-0.mp4",
        "train-episode-2.mp4",
    ]
    env = make_env("dm_control/cheetah-run-v0", render_mode="rgb_array")
    env.reset(seed=0)
    height, width, _ = env.render().shape
    env.close()
    for video in videos.iterdir():
        with imageio.get_reader(video, format="FFMPEG") as reader:
            # 101 frames recorded; moviepy writes 100 of them (its duration rounds down).
            assert reader.count_frames() >= 100
            assert reader.get_data(0).shape == (height, width, 3)


class _TerminatesEveryStep(gym.Wrapper):
    def step(self, action):
        obs, reward, _, truncated, info = self.env.step(action)
        return obs, reward, True, truncated, info


def test_terl_actor_objective_drops_the_next_state_value_after_a_terminal_step(tmp_path):
    env_id = "terl-test/TerminatingPendulum-v0"
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=lambda **kw: _TerminatesEveryStep(gym.make("Pendulum-v1")))
    script = load_script("sac_terl")
    # Every transition ends its episode: gamma cannot matter, in the target nor in the objective.
    runs = {}
    for gamma in (0.0, 0.99):
        args = tiny_args(
            tmp_path / str(gamma), env_id=env_id, max_episode_steps=None, eval_episodes=1
        )
        script.main(script.Args(**args, gamma=gamma, alpha=1e-2))
        runs[gamma] = torch.load(
            tmp_path / str(gamma) / "TerminatingPendulum__sac_terl__seed1" / "model.pt",
            weights_only=True,
        )
    for part in ("actor", "encoder_state"):
        for name, weight in runs[0.0][part].items():
            assert torch.equal(weight, runs[0.99][part][name]), (part, name)


def test_run_folder_guards_against_overwrite_and_missing_checkpoints(tmp_path):
    script = load_script("sac")
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        script.main(script.Args(**tiny_args(tmp_path), resume=True))
    (tmp_path / "cheetah-run__sac__seed1").mkdir()
    (tmp_path / "cheetah-run__sac__seed1" / "summary.json").write_text("{}")
    with pytest.raises(FileExistsError, match="--resume"):
        script.main(script.Args(**tiny_args(tmp_path)))
    with pytest.raises(TypeError, match="Box action space"):
        script.main(script.Args(**tiny_args(tmp_path, env_id="CartPole-v1"), run_name="cp"))
    with pytest.raises(ValueError, match="learning-starts"):
        script.main(script.Args(**tiny_args(tmp_path, learning_starts=10), run_name="ls"))


BAD_RUN_NAMES = ["../../escaped", "..", ".", "", "/tmp/elsewhere", "a/b", "a\\b"]


@pytest.mark.parametrize("run_name", BAD_RUN_NAMES)
@pytest.mark.parametrize("name", SCRIPT_NAMES)
def test_a_run_name_that_is_not_one_folder_name_is_refused(tmp_path, name, run_name):
    script = load_script(name)
    output_dir = tmp_path / "runs" / "sweep"
    # As the command line gives it: tyro reads it with the script's own Args.
    args = tyro.cli(script.Args, args=["--output-dir", str(output_dir), "--run-name", run_name])
    with pytest.raises(ValueError, match=r"--run-name .*: a run's name is one folder name"):
        script.main(args)
    assert not any(tmp_path.iterdir())  # nothing written, inside --output-dir or out of it


def test_the_run_folder_refuses_a_run_name_that_leaves_the_output_dir(tmp_path):
    from terl_wrappers.rl import SACArgs
    from terl_wrappers.rl.run_folder import RunFolder

    # Also for a caller that builds the folder without validate().
    with pytest.raises(ValueError, match=r"--run-name '\.\./x'"):
        RunFolder(SACArgs(output_dir=str(tmp_path / "runs"), run_name="../x"), "sac")
    assert not any(tmp_path.iterdir())
    folder = RunFolder(SACArgs(output_dir=str(tmp_path / "runs"), run_name="..x. y"), "sac")
    assert folder.path == tmp_path / "runs" / "..x. y" and folder.path.is_dir()


@pytest.mark.parametrize(
    ("name", "override", "flag"),
    [
        ("sac", {"gamma": math.nan}, "--gamma"),
        ("sac", {"gamma": math.inf}, "--gamma"),
        ("sac", {"seed": -1}, "--seed"),
        ("sac", {"torch_threads": -1}, "--torch-threads"),
        ("sac", {"init_temperature": 0.0}, "--init-temperature"),
        ("sac", {"init_temperature": -0.1}, "--init-temperature"),
        ("sac_rpc", {"kl_budget": math.nan}, "--kl-budget"),
        ("sac_rpc", {"kl_budget": math.inf}, "--kl-budget"),
        # A NaN or huge bit target made alpha NaN (or froze it), and the run still exited 0.
        ("sac_terl", {"autotune_alpha": True, "target_bits": math.nan}, "--target-bits"),
        ("sac_terl", {"autotune_alpha": True, "target_bits": -math.inf}, "--target-bits"),
        ("sac_terl", {"autotune_alpha": True, "target_bits": 1e39}, "--target-bits"),
        ("sac_terl", {"autotune_alpha": True, "target_bits": -2e6}, "--target-bits"),
    ],
)
def test_settings_that_cannot_work_are_refused_before_the_run_starts(
    tmp_path, name, override, flag
):
    script = load_script(name)
    with pytest.raises(ValueError, match=flag):
        script.main(script.Args(**{**tiny_args(tmp_path), **override}))
    assert not any(tmp_path.iterdir())  # no run folder: nothing was started


@pytest.mark.parametrize(
    ("name", "part"), [("sac_terl", "entropy_model"), ("sac_rpc", "latent_model")]
)
def test_hidden_dim_leaves_the_methods_own_networks_at_256(tmp_path, name, part):
    script = load_script(name)
    args = tiny_args(tmp_path, total_timesteps=260, max_episode_steps=50, eval_episodes=1)
    script.main(script.Args(**args, hidden_dim=32))
    state = torch.load(tmp_path / f"cheetah-run__{name}__seed1" / "model.pt", weights_only=True)
    assert state["actor_config"]["hidden_dim"] == 32
    assert state["encoder"]["config"]["hidden_dim"] == 256
    weights = [t for t in state["extra"][part].values() if t.ndim == 2]
    assert weights and all(256 in w.shape and 32 not in w.shape for w in weights)


def test_resume_refuses_settings_that_change_the_run_and_other_scripts_checkpoints(tmp_path):
    script = load_script("sac")
    args = tiny_args(tmp_path, total_timesteps=300, checkpoint_every=100, run_name="r")
    script.main(script.Args(**args))  # its last checkpoint is at step 200
    # Another task and batch size, which ran to the end before, mixing two runs silently.
    changed = {**args, "env_id": "dm_control/walker-run-v0", "batch_size": 32}
    with pytest.raises(ValueError, match="would change the run") as refused:
        script.main(script.Args(**changed, resume=True))
    assert "--env-id dm_control/cheetah-run-v0 -> dm_control/walker-run-v0" in str(refused.value)
    assert "--batch-size 64 -> 32" in str(refused.value)
    # Another script's checkpoint: TERL's networks would not fit (a tensor size mismatch),
    # LZ-SAC's would, with the same entries (a silent resume).
    for other in ("sac_terl", "sac_lzsac"):
        other_script = load_script(other)
        with pytest.raises(ValueError, match=r"written by another script \(sac\.py\)"):
            other_script.main(other_script.Args(**args, resume=True))
    # How long it runs and how often it logs, evaluates and checkpoints may change.
    longer = {**args, "total_timesteps": 400, "log_every": 100, "eval_every": 200}
    summary = script.main(script.Args(**{**longer, "checkpoint_every": 300}, resume=True))
    assert summary["steps"] == 400
    assert len(scalars(tmp_path / "r")["charts/episodic_return"]) == 4  # steps 100 to 400


def test_resume_with_networks_of_other_sizes_says_so_before_loading(tmp_path):
    script = load_script("sac_terl")
    args = tiny_args(tmp_path, total_timesteps=300, checkpoint_every=100, run_name="r")
    script.main(script.Args(**args, hidden_dim=32, terl_hidden_dim=32))
    # A checkpoint of a version where --hidden-dim set the entropy model's width too.
    path = tmp_path / "r" / "checkpoint.pt"
    checkpoint = torch.load(path, weights_only=False)
    del checkpoint["args"]["terl_hidden_dim"]
    torch.save(checkpoint, path)
    with pytest.raises(ValueError, match="other sizes than this run's") as refused:
        script.main(script.Args(**{**args, "total_timesteps": 400}, hidden_dim=32, resume=True))
    assert "model.encoder.0.weight (32, 17) -> (256, 17)" in str(refused.value)
    assert "--terl-hidden-dim" in str(refused.value)


def test_a_run_killed_before_its_first_checkpoint_starts_again(tmp_path):
    args = tiny_args(tmp_path, total_timesteps=300, checkpoint_every=10**6)
    command = [sys.executable, str(SCRIPTS / "sac.py"), *cli(args), "--run-name", "killed"]
    killed = subprocess.Popen(command, env={**os.environ, "PYTHONHASHSEED": "0"})
    folder = tmp_path / "killed"
    deadline = time.monotonic() + 300
    while not any(folder.glob("events.out.tfevents.*")) and killed.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert killed.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    assert not (folder / "checkpoint.pt").exists()
    (folder / ".checkpoint.pt.k1ll3d.tmp").write_bytes(b"PK\x03\x04")  # a write cut short
    shutil.copytree(folder, tmp_path / "killed_resumed")

    script = load_script("sac")
    for name, resume in (("killed", False), ("killed_resumed", True)):
        summary = script.main(script.Args(**args, run_name=name, resume=resume))
        run = tmp_path / name
        assert summary["steps"] == 300
        assert not list(run.glob(".*.tmp"))
        assert len(list(run.glob("events.out.tfevents.*"))) == 1  # the killed run's are gone
        assert len(scalars(run)["charts/episodic_return"]) == 3


def test_a_run_folder_in_use_by_another_process_is_refused(tmp_path):
    folder = tmp_path / "busy"
    folder.mkdir()
    hold = "import fcntl, sys, time; f = open(sys.argv[1], 'a'); fcntl.lockf(f, fcntl.LOCK_EX)"
    holder = subprocess.Popen(
        [sys.executable, "-c", f"{hold}; print(flush=True); time.sleep(120)", folder / ".lock"],
        stdout=subprocess.PIPE,
    )
    try:
        holder.stdout.readline()  # the lock is held
        script = load_script("sac")
        with pytest.raises(RuntimeError, match="in use"):
            script.main(script.Args(**tiny_args(tmp_path), run_name="busy"))
    finally:
        holder.kill()
        holder.wait()


def cli(args: dict) -> list[str]:
    out = []
    for key, value in args.items():
        flag = "--" + key.replace("_", "-")
        if isinstance(value, bool):
            out.append(flag if value else "--no-" + key.replace("_", "-"))
        else:
            out += [flag, str(value)]
    return out


@pytest.mark.parametrize("name", SCRIPT_NAMES)
def test_resume_after_a_forced_kill_gives_the_uninterrupted_result(tmp_path, name):
    args = tiny_args(tmp_path, total_timesteps=700, checkpoint_every=300)
    command = [sys.executable, str(SCRIPTS / f"{name}.py"), *cli(args)]
    env = {**os.environ, "PYTHONHASHSEED": "0"}

    subprocess.run([*command, "--run-name", "straight"], check=True, env=env, timeout=600)

    killed = subprocess.Popen([*command, "--run-name", "killed"], env=env)
    checkpoint = tmp_path / "killed" / "checkpoint.pt"
    deadline = time.monotonic() + 600
    while not checkpoint.exists() and killed.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert killed.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    assert not (tmp_path / "killed" / "model.pt").exists()
    subprocess.run([*command, "--run-name", "killed", "--resume"], check=True, env=env, timeout=600)

    straight = torch.load(tmp_path / "straight" / "model.pt", weights_only=True)
    resumed = torch.load(tmp_path / "killed" / "model.pt", weights_only=True)
    for key, tensor in straight["actor"].items():
        assert torch.equal(tensor, resumed["actor"][key]), key
    for part in ("entropy_model", "latent_model"):
        for key, tensor in straight["extra"].get(part, {}).items():
            assert torch.equal(tensor, resumed["extra"][part][key]), key
    a = json.loads((tmp_path / "straight" / "summary.json").read_text())
    b = json.loads((tmp_path / "killed" / "summary.json").read_text())
    assert a == b
    returns = scalars(tmp_path / "killed")["charts/episodic_return"]
    assert len(returns) == 7  # one value per episode: nothing duplicated by the resume


def test_sac_with_paper_defaults_learns_pendulum(tmp_path):
    """A broken loss would not get here: random play scores about -1200 on Pendulum.

    Measured on 2 cores (several runs): evaluations swing between about -1000 and -150 from
    step 4000 on, while the policy settles; the best of steps 6000-10000 is about -150.
    """
    script = load_script("sac")
    script.main(
        script.Args(
            env_id="Pendulum-v1",
            total_timesteps=10_000,
            learning_starts=1_000,
            eval_every=1_000,
            eval_episodes=5,
            log_every=1_000,
            output_dir=str(tmp_path),
            progress=False,
        )
    )
    returns = scalars(tmp_path / "Pendulum-v1__sac__seed1")["eval/return"]
    assert len(returns) == 10
    assert max(returns[5:]) > -300, returns
