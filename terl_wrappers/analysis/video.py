"""Gait videos and filmstrips of trained policies (the paper's gait figure).

A policy's ``model.pt`` is rolled out with its deterministic (mean) action in
``make_env(env_id, render_mode="rgb_array")`` and rendered offscreen (``MUJOCO_GL=egl`` on a
machine without a display, which the package selects when unset). Frame sizes are passed the way
each family takes them: ``render_kwargs={"width", "height", "camera_id"}`` for dm_control through
Shimmy (camera 0, the tasks' tracking camera, unless told otherwise), ``width``/``height``
(and ``camera_id``) keyword arguments for ``terl/H1Walk-v0`` and Gymnasium's MuJoCo envs.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from terl_wrappers.analysis.runs import (
    POLICY_FILE,
    RunInfo,
    check_policy_fits,
    find_runs,
    method_label,
    order_methods,
    task_label,
    torch_threads,
)
from terl_wrappers.envs import make_env
from terl_wrappers.envs.factory import DMC_PREFIX
from terl_wrappers.rl import load_policy
from terl_wrappers.spaces import ActionNormalizer

#: Playback rate aimed at when ``every`` is not given: about this many frames per second.
TARGET_FPS = 30.0


@dataclass
class Rollout:
    """Frames of one rendered rollout.

    Attributes:
        frames: ``(height, width, 3)`` uint8 images.
        steps: The env step each frame shows (0 = after reset).
        fps: Real-time playback rate of the frames.
        episode_return: Return of the steps taken.
        run: The run that was rolled out.
    """

    frames: list[np.ndarray]
    steps: list[int]
    fps: float
    episode_return: float
    run: RunInfo


def _render_env(
    env_id: str,
    width: int,
    height: int,
    camera_id: int | None,
) -> Any:
    kwargs: dict[str, Any] = {}
    if env_id.startswith(DMC_PREFIX):
        render = {"width": width, "height": height}
        if camera_id is not None:
            render["camera_id"] = camera_id
        env = make_env(
            env_id, render_mode="rgb_array", record_statistics=False, render_kwargs=render, **kwargs
        )
        if camera_id is None and env.unwrapped._env.physics.model.ncam > 0:
            env.unwrapped.render_kwargs["camera_id"] = 0
        return env
    kwargs.update(width=width, height=height)
    if camera_id is not None:
        kwargs["camera_id"] = camera_id
    return make_env(env_id, render_mode="rgb_array", record_statistics=False, **kwargs)


def _check_positive(**values: int) -> None:
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")


def render_rollout(
    policy: str | os.PathLike[str] | RunInfo,
    *,
    steps: int = 500,
    every: int | None = None,
    start: int = 0,
    frames: int | None = None,
    width: int = 480,
    height: int = 360,
    camera_id: int | None = None,
    seed: int = 0,
    env_id: str | None = None,
) -> Rollout:
    """Roll a policy out and render a frame every ``every`` steps from step ``start``.

    Args:
        policy: A run folder, its ``model.pt``, or a :class:`RunInfo`.
        steps: Env steps to run at most (the episode may end sooner).
        every: Steps between frames; default: the step rate divided by about 30 fps (real time).
        start: First step to render (0 = the state after reset).
        frames: Stop after this many frames (default: no limit).
        width: Frame width in pixels.
        height: Frame height in pixels.
        camera_id: Camera to render from (default: camera 0 on dm_control, the env's own else).
        seed: Reset seed.
        env_id: Render on this task instead of the policy's own.

    Raises:
        FileNotFoundError: If the policy file does not exist.
        ValueError: If a count is not positive, the policy's observation or action size is not
            the env's (``env_id`` of another task), or no frame was rendered (episode too
            short).
    """
    _check_positive(steps=steps, width=width, height=height)
    if every is not None:
        _check_positive(every=every)
    if frames is not None:
        _check_positive(frames=frames)
    if start < 0:
        raise ValueError(f"start must be >= 0, got {start}")
    run = policy if isinstance(policy, RunInfo) else find_runs(policy, needs=POLICY_FILE)[0]
    net, meta = load_policy(run.policy_path)
    task_id = env_id or meta["env_id"]
    env = _render_env(task_id, width, height, camera_id)
    try:
        check_policy_fits(
            net, env, policy_path=run.policy_path, env_id=task_id, trained_on=meta["env_id"]
        )
        dt = float(getattr(env.unwrapped, "dt", 0.0)) or 1.0 / env.metadata.get("render_fps", 30)
        if every is None:
            every = max(1, round(1.0 / dt / TARGET_FPS))
        scaler = ActionNormalizer(env.action_space)
        obs, _ = env.reset(seed=seed)
        images, shown, total = [], [], 0.0

        def capture(t: int) -> None:
            if t >= start and (t - start) % every == 0 and (frames is None or len(images) < frames):
                images.append(np.asarray(env.render(), dtype=np.uint8))
                shown.append(t)

        capture(0)
        with torch_threads(1):
            for t in range(1, steps + 1):
                obs, reward, terminated, truncated, _ = env.step(scaler.to_env(net.act(obs)))
                total += float(reward)
                capture(t)
                if terminated or truncated or (frames is not None and len(images) >= frames):
                    break
    finally:
        env.close()
    if not images:
        raise ValueError(f"no frame rendered: the episode ended before step {start}")
    return Rollout(images, shown, 1.0 / (dt * every), total, run)


def save_video(frames: Sequence[np.ndarray], output: str | os.PathLike[str], fps: float) -> Path:
    """Write frames as MP4 (H.264, imageio-ffmpeg) or GIF, by ``output``'s suffix.

    GIF frame delays are rounded to 10 ms (the format's unit), at least 20 ms.

    Raises:
        ValueError: For another suffix, no frames, or a non-positive fps.
    """
    import imageio.v2 as imageio

    path = Path(output)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ValueError(f"video output must end in .mp4 or .gif, got {path.name!r}")
    if not frames:
        raise ValueError("no frames to write")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        # GIF delays are whole centiseconds (Pillow truncates), and viewers slow delays under
        # 20 ms down: round to the nearest 10 ms, at least 20 ms.
        delay_ms = max(20, 10 * round(100.0 / fps))
        imageio.mimwrite(path, list(frames), format="GIF", duration=delay_ms, loop=0)
    else:
        # macro_block_size=2: H.264 (yuv420p) needs even sizes; odd ones are padded by one pixel.
        with imageio.get_writer(
            path, format="FFMPEG", fps=fps, codec="libx264", quality=7, macro_block_size=2
        ) as writer:
            for frame in frames:
                writer.append_data(frame)
    return path


def record_video(
    policy: str | os.PathLike[str],
    output: str | os.PathLike[str] = "gait.mp4",
    *,
    steps: int = 500,
    every: int | None = None,
    width: int = 480,
    height: int = 360,
    camera_id: int | None = None,
    seed: int = 0,
    env_id: str | None = None,
) -> Path:
    """Render a policy's gait to an MP4 or GIF (by ``output``'s suffix), in real time.

    See :func:`render_rollout` for the arguments. Returns the video's path.
    """
    rollout = render_rollout(
        policy,
        steps=steps,
        every=every,
        width=width,
        height=height,
        camera_id=camera_id,
        seed=seed,
        env_id=env_id,
    )
    return save_video(rollout.frames, output, rollout.fps)


def filmstrip(
    policies: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    output: str | os.PathLike[str] = "filmstrip.png",
    *,
    frames: int = 8,
    every: int = 5,
    start: int = 100,
    width: int = 240,
    height: int = 240,
    camera_id: int | None = None,
    seed: int = 0,
) -> Path:
    """A PNG of ``frames`` frames ``every`` steps apart from step ``start``, one row per policy.

    Several policies (e.g. one per method, on one task) give the paper's gait comparison: rows
    labelled by method, columns by step.

    Args:
        policies: Run folders or ``model.pt`` files (or a folder above run folders).
        output: The image (``.png``; ``.svg``/``.pdf`` also work).
        frames: Frames per row.
        every: Steps between frames.
        start: Step of the first frame.
        width: Width of one frame in pixels.
        height: Height of one frame in pixels.
        camera_id: Camera (default: camera 0 on dm_control, the env's own else).
        seed: Reset seed.

    Raises:
        ValueError: If a count is out of range or an episode ends before ``start``.
    """
    _check_positive(frames=frames, every=every)
    runs = find_runs(policies, needs=POLICY_FILE)
    rank = {m: i for i, m in enumerate(order_methods(r.method for r in runs))}
    runs.sort(key=lambda r: (rank[r.method], r.seed is None, r.seed or 0, r.run))
    rollouts = [
        render_rollout(
            run,
            steps=start + every * (frames - 1),
            every=every,
            start=start,
            frames=frames,
            width=width,
            height=height,
            camera_id=camera_id,
            seed=seed,
        )
        for run in runs
    ]
    fig = Figure(figsize=(1.6 * frames * width / height + 0.8, 1.7 * len(rollouts) + 0.5))
    axes = fig.subplots(len(rollouts), 1, squeeze=False)[:, 0]
    gap = np.full((height, max(2, width // 40), 3), 255, dtype=np.uint8)
    for ax, rollout in zip(axes, rollouts, strict=True):
        pieces = []
        for i, frame in enumerate(rollout.frames):
            pieces += [frame] if i == 0 else [gap, frame]
        ax.imshow(np.concatenate(pieces, axis=1))
        stride = width + gap.shape[1]
        ax.set_xticks([width / 2 + i * stride for i in range(len(rollout.frames))])
        ax.set_xticklabels([f"t={t}" for t in rollout.steps], fontsize=8)
        ax.set_yticks([])
        seed_text = "" if rollout.run.seed is None else f"\nseed {rollout.run.seed}"
        ax.set_ylabel(f"{method_label(rollout.run.method)}{seed_text}", fontsize=9)
        for spine in ax.spines.values():
            spine.set_visible(False)
    task = runs[0].task
    fig.suptitle(f"Gait on {task_label(task)}: every {every} steps from step {start}")
    fig.set_layout_engine("constrained")
    path = Path(output)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path
