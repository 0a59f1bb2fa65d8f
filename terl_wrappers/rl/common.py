"""Plumbing the CleanRL-style scripts share: policies, evaluation, checkpoints.

No algorithm lives here: the losses, their update order and the environment loop are written out
in each script, which calls these helpers.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from terl_wrappers.entropy_model import EntropyModelConfig
from terl_wrappers.io import atomic_torch_save, atomic_write, atomic_write_text, load_torch_file
from terl_wrappers.layers import mlp, mlp_forward_numpy, mlp_views, squash_log_std
from terl_wrappers.rl.args import SACArgs
from terl_wrappers.rl.external import EXTERNAL_FORMAT
from terl_wrappers.rl.networks import GaussianEncoder, SquashedGaussianActor
from terl_wrappers.rl.replay import ReplayBuffer
from terl_wrappers.spaces import ActionNormalizer

POLICY_FORMAT = "terl-wrappers/policy"
#: The layout of ``model.pt`` that :func:`load_policy` reads (every policy file has said 1).
POLICY_VERSION = 1
CHECKPOINT_FORMAT = "terl-wrappers/run-checkpoint"
#: The layout of a run checkpoint that :func:`load_checkpoint` reads.
CHECKPOINT_VERSION = 1

_Layers = list[tuple[np.ndarray, np.ndarray]]
_NumpyLayers = tuple[_Layers | None, _Layers]
"""The encoder's layers (``None``: no encoder) and the actor's, as NumPy views."""


def episode_seed(seed: int, episode: int) -> int:
    """The reset seed of training episode ``episode`` of a run seeded ``seed``.

    Every episode is reset with its own seed, so a run resumed at an episode boundary replays
    exactly what the uninterrupted run would have seen.
    """
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


class Policy(nn.Module):
    """What a trained run acts with: an optional encoder, then the squashed Gaussian actor.

    Args:
        actor: The actor head.
        encoder: Maps the flat state to the actor's input (TERL: ``z = e(s)``); ``None`` for SAC.
            A stochastic encoder (RPC's) has a ``sample`` method, used when acting
            stochastically; calling it gives the mean, used when acting deterministically.

    Attributes:
        actor: The actor head.
        encoder: The encoder, or ``nn.Identity()`` when there is none.
    """

    def __init__(self, actor: SquashedGaussianActor, encoder: nn.Module | None = None) -> None:
        super().__init__()
        self.actor = actor
        self.encoder = encoder if encoder is not None else nn.Identity()
        self._numpy_cache: tuple[list[tuple[torch.Tensor, int]], _NumpyLayers | None] | None = None

    def features(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        """The actor's input for a batch of flat states (a sample of a stochastic encoder's
        latent unless ``deterministic``)."""
        if not deterministic and hasattr(self.encoder, "sample"):
            return self.encoder.sample(obs)
        return self.encoder(obs)

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """A normalized action for one flat observation (mean action if ``deterministic``).

        On the CPU, with the project's MLPs, this runs in NumPy on views of the parameters:
        the same function, about five times faster than a torch forward for a single state
        (the step loop and every evaluation act once per env step). The noise of a stochastic
        action comes from torch's global generator either way, so seeding and checkpoints
        behave the same.
        """
        layers = self._numpy_layers()
        if layers is None:
            return self._act_torch(obs, deterministic)
        encoder, actor = layers
        x = np.asarray(obs, dtype=np.float32)
        if encoder is not None:
            x = mlp_forward_numpy(encoder, x)
        mean, raw_log_std = np.split(mlp_forward_numpy(actor, x), 2)
        if deterministic:
            return np.tanh(mean)
        log_std = squash_log_std(raw_log_std, self.actor.log_std_min, self.actor.log_std_max)
        noise = torch.randn(mean.shape[0]).numpy()
        return np.tanh(mean + noise * np.exp(log_std))

    @torch.inference_mode()
    def _act_torch(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        weight = next(self.actor.parameters())
        obs_tensor = torch.as_tensor(obs, dtype=weight.dtype, device=weight.device)[None]
        x = self.features(obs_tensor, deterministic)
        action = self.actor.deterministic(x) if deterministic else self.actor.sample(x)[0]
        return action[0].float().cpu().numpy()

    def _numpy_layers(self) -> _NumpyLayers | None:
        """NumPy views of the encoder's and actor's layers (``None``: act through torch).

        Rebuilt when a parameter's storage moved (``.to(...)``, a dtype change); in-place
        updates (optimizer steps, ``load_state_dict``) show through the views.
        """
        if self._numpy_cache is not None:
            params, layers = self._numpy_cache
            if all(p.data_ptr() == pointer for p, pointer in params):
                return layers
        no_encoder = isinstance(self.encoder, nn.Identity)
        encoder = None if no_encoder else mlp_views(self.encoder)
        actor = mlp_views(self.actor.net)
        usable = actor is not None and (no_encoder or encoder is not None)
        layers = (encoder, actor) if usable else None
        self._numpy_cache = ([(p, p.data_ptr()) for p in self.parameters()], layers)
        return layers


def _check_version(
    path: str | os.PathLike[str], version: object, what: str, supported: int
) -> None:
    """Refuse a file whose format version is not the one this code reads."""
    if version != supported:
        raise ValueError(
            f"{path} is a {what} of format version {version!r}; this terl-wrappers reads "
            f"version {supported}"
        )


def save_policy(
    path: str | os.PathLike[str],
    policy: Policy,
    *,
    algorithm: str,
    env_id: str,
    encoder: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``model.pt``: what :func:`load_policy` needs to rebuild and run the policy.

    Args:
        path: File to write (atomically).
        policy: The policy.
        algorithm: Name of the script that trained it (``"sac"``, ``"sac_terl"``, ...).
        env_id: The task it was trained on.
        encoder: ``None`` for a policy on the raw state, else ``{"kind": ..., "config": ...}``
            telling :func:`load_policy` how to rebuild ``policy.encoder``.
        extra: More state to keep (e.g. the whole entropy model), plain values and tensors.
    """
    return atomic_torch_save(
        {
            "format": POLICY_FORMAT,
            "version": POLICY_VERSION,
            "algorithm": algorithm,
            "env_id": env_id,
            "actor_config": policy.actor.config,
            "actor": policy.actor.state_dict(),
            "encoder": encoder,
            "encoder_state": None if encoder is None else policy.encoder.state_dict(),
            "extra": extra or {},
        },
        path,
    )


def build_encoder(spec: dict[str, Any]) -> nn.Module:
    """The encoder module described by a policy file's ``encoder`` entry."""
    if spec["kind"] == "terl":
        c = EntropyModelConfig(**spec["config"])
        return mlp(c.obs_dim, c.hidden_dim, c.latent_dim, c.num_layers)
    if spec["kind"] == "rpc":
        return GaussianEncoder(**spec["config"])
    raise ValueError(f"unknown encoder kind {spec['kind']!r} in policy file")


def load_policy(path: str | os.PathLike[str]) -> tuple[Policy, dict[str, Any]]:
    """Rebuild a policy saved by any of the project's scripts, or imported from another library.

    A ``model.pt`` of :data:`~terl_wrappers.rl.external.EXTERNAL_FORMAT` (``terl import-sb3``)
    gives a :class:`~terl_wrappers.rl.external.CallablePolicy` with the same ``act``.

    Returns:
        The policy (in eval mode, on the CPU) and the file's metadata (algorithm, env_id, extra).

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If it is not a policy file of this project, or one of another format
            version (:data:`POLICY_VERSION` is the one read).
    """
    state = load_torch_file(path, what="policy file")
    if isinstance(state, dict) and state.get("format") == EXTERNAL_FORMAT:
        # A run imported from another library (terl import-sb3): model.pt points at its file.
        from terl_wrappers.rl.external import load_external_policy

        return load_external_policy(Path(path), state)
    if not isinstance(state, dict) or state.get("format") != POLICY_FORMAT:
        holds = "" if isinstance(state, dict) else f": it holds a {type(state).__name__}"
        raise ValueError(
            f"{path} is not a terl-wrappers policy file (model.pt){holds}; pass the model.pt "
            "that a training script wrote (save_policy)"
        )
    _check_version(path, state.get("version"), "policy file", POLICY_VERSION)
    try:
        actor = SquashedGaussianActor(**state["actor_config"])
        actor.load_state_dict(state["actor"])
        encoder = None
        if state["encoder"] is not None:
            encoder = build_encoder(state["encoder"])
            encoder.load_state_dict(state["encoder_state"])
        meta = {k: state[k] for k in ("algorithm", "env_id", "extra")}
    except (KeyError, TypeError, RuntimeError) as err:  # a damaged or hand-made file
        raise ValueError(
            f"policy file {path} is incomplete or damaged ({type(err).__name__}: {err}): "
            "pass the model.pt that a training script wrote (save_policy), or train the run again"
        ) from None
    return Policy(actor, encoder).eval(), meta


@dataclass
class EvalResult:
    """Evaluation episodes: returns and the trajectories the analysis tools read.

    Attributes:
        returns: Return of each episode, shape ``(episodes,)``.
        lengths: Steps of each episode, shape ``(episodes,)``.
        states: The states the actions were chosen on, all episodes concatenated, ``(N, obs_dim)``.
        actions: The actions sent to the env (its scale), ``(N, action_dim)``.
        rewards: The rewards received, ``(N,)``.
    """

    returns: np.ndarray
    lengths: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray

    @property
    def mean_return(self) -> float:
        """Mean return over the episodes."""
        return float(self.returns.mean())

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write an ``.npz``: ``states`` (N, obs_dim), ``actions`` (N, action_dim, the env's
        scale), ``rewards`` (N,), all episodes concatenated, and ``lengths``, ``returns``."""
        arrays = {
            "states": self.states,
            "actions": self.actions,
            "rewards": self.rewards,
            "lengths": self.lengths,
            "returns": self.returns,
        }
        return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def evaluate(
    policy: Policy,
    env: gym.Env[Any, Any],
    scaler: ActionNormalizer,
    episodes: int,
    seed: int,
    deterministic: bool = True,
) -> EvalResult:
    """Run ``episodes`` episodes (reset seeds ``seed, seed+1, ...``) and record them.

    ``states`` are the observations the actions were chosen on; the next state of the last step
    of an episode is not included.
    """
    returns, lengths, states, actions, rewards = [], [], [], [], []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        done, total, length = False, 0.0, 0
        while not done:
            action = scaler.to_env(policy.act(obs, deterministic=deterministic))
            next_obs, reward, terminated, truncated, _ = env.step(action)
            states.append(np.asarray(obs, np.float32))
            actions.append(np.asarray(action, np.float32).reshape(-1))
            rewards.append(float(reward))
            total += float(reward)
            length += 1
            obs, done = next_obs, terminated or truncated
        returns.append(total)
        lengths.append(length)
    return EvalResult(
        returns=np.asarray(returns),
        lengths=np.asarray(lengths),
        states=np.stack(states),
        actions=np.stack(actions),
        rewards=np.asarray(rewards, np.float32),
    )


def _rng_state(np_rng: np.random.Generator) -> dict[str, Any]:
    state: dict[str, Any] = {"torch": torch.get_rng_state(), "numpy": np_rng.bit_generator.state}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict[str, Any], np_rng: np.random.Generator) -> None:
    torch.set_rng_state(state["torch"])
    np_rng.bit_generator.state = state["numpy"]
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(
    path: str | os.PathLike[str],
    *,
    step: int,
    episode: int,
    args: Any,
    stateful: dict[str, Any],
    replay: ReplayBuffer,
    np_rng: np.random.Generator,
    script: str | None = None,
) -> Path:
    """Write everything a resumed run needs, atomically.

    Args:
        path: The checkpoint file.
        step: Env steps taken; the run resumes here.
        episode: Index of the next training episode (its reset seed follows from it).
        args: The run's arguments (a dataclass), compared with a resumed run's.
        stateful: Named modules and optimizers (saved by ``state_dict()``) and tensors such as
            ``log_temperature`` (saved as values).
        replay: The replay buffer (its stored part and its sampler's RNG).
        np_rng: The script's NumPy generator; the torch (and CUDA) RNG states are saved too.
        script: The name of the script that writes it, which :func:`load_checkpoint` checks.
    """
    state = {
        name: obj.detach().clone() if isinstance(obj, torch.Tensor) else obj.state_dict()
        for name, obj in stateful.items()
    }
    return atomic_torch_save(
        {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "script": script,
            "step": step,
            "episode": episode,
            "args": dataclasses.asdict(args),
            "state": state,
            "replay": replay.state_dict(),
            "rng": _rng_state(np_rng),
        },
        path,
    )


def load_checkpoint(
    path: str | os.PathLike[str],
    *,
    stateful: dict[str, Any],
    replay: ReplayBuffer,
    np_rng: np.random.Generator,
    script: str | None = None,
    args: SACArgs | None = None,
) -> tuple[int, int]:
    """Restore what :func:`save_checkpoint` wrote into the same objects.

    Nothing is restored unless the checkpoint fits: written by ``script``, with the same entries
    as ``stateful``, and (given ``args``) with the same settings outside ``SACArgs.RESUMABLE``
    and a step below ``args.total_timesteps``.

    Returns:
        ``(step, episode)`` to continue from.

    Raises:
        FileNotFoundError: If the file does not exist.
        ValueError: If it is not a run checkpoint, is one of another format version
            (:data:`CHECKPOINT_VERSION` is the one read), or does not fit (the message says how).
    """
    ckpt = load_torch_file(path, what="run checkpoint")
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a terl-wrappers run checkpoint")
    # Checkpoints written before versions were recorded have version 1's layout.
    _check_version(path, ckpt.get("version", 1), "run checkpoint", CHECKPOINT_VERSION)
    writer = ckpt.get("script")  # None in checkpoints of older versions
    if script is not None and writer is not None and writer != script:
        raise ValueError(
            f"{path} was written by another script ({writer}.py), not {script}.py: resume it "
            f"with {writer}.py, or choose another --run-name / --output-dir"
        )
    missing = sorted(set(stateful) - set(ckpt["state"]))
    if missing:
        raise ValueError(f"{path} was written by another script: it has no {missing}")
    unknown = sorted(set(ckpt["state"]) - set(stateful))
    if unknown:
        raise ValueError(f"{path} was written by another script: it also holds {unknown}")
    if args is not None:
        conflicts = args.resume_conflicts(ckpt["args"])
        if conflicts:
            raise ValueError(
                f"--resume: settings that would change the run differ from those in {path}:\n  "
                + "\n  ".join(conflicts)
                + "\nresume with the run's settings, or start another run (--run-name)"
            )
        if ckpt["step"] >= args.total_timesteps:
            raise ValueError(
                f"--resume: {path} is at step {ckpt['step']}, not below --total-timesteps "
                f"{args.total_timesteps}; pass a larger --total-timesteps to continue"
            )
    # Before any state changes: a network of another size would fail halfway, in torch's terms.
    resized = [
        f"{name}.{key} {tuple(saved.shape)} -> {tuple(mine.shape)}"
        for name, obj in stateful.items()
        if isinstance(obj, nn.Module)
        for key, mine in obj.state_dict().items()
        if (saved := ckpt["state"][name].get(key)) is not None and saved.shape != mine.shape
    ]
    if resized:
        raise ValueError(
            f"--resume: the networks in {path} have other sizes than this run's:\n  "
            + "\n  ".join(resized[:4])
            + "\nresume with the run's sizes. A checkpoint written before --terl-hidden-dim and "
            "--rpc-hidden-dim existed took their width from --hidden-dim: pass it to them too"
        )
    for name, obj in stateful.items():
        if isinstance(obj, torch.Tensor):
            with torch.no_grad():
                obj.copy_(ckpt["state"][name])
        else:
            obj.load_state_dict(ckpt["state"][name])
    replay.load_state_dict(ckpt["replay"])
    _set_rng_state(ckpt["rng"], np_rng)
    return int(ckpt["step"]), int(ckpt["episode"])


def write_summary(path: str | os.PathLike[str], summary: dict[str, Any]) -> Path:
    """Write the run's final numbers as JSON (atomically)."""
    return atomic_write_text(path, json.dumps(summary, indent=2, sort_keys=True) + "\n")
