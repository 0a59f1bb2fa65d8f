"""The policy a run acts with: acting, the encoder it runs on, and its file ``model.pt``.

:func:`save_policy` writes what :func:`load_policy` needs to rebuild the :class:`Policy` of any
of the project's scripts, on the raw state or on TERL's or RPC's encoder; a ``model.pt``
imported from another library loads as a :class:`~terl_wrappers.rl.external.CallablePolicy`
with the same ``act``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from terl_wrappers.entropy_model import EntropyModelConfig
from terl_wrappers.io import atomic_torch_save, check_format_version, load_torch_file
from terl_wrappers.layers import mlp, mlp_forward_numpy, mlp_views, squash_log_std
from terl_wrappers.rl.external import EXTERNAL_FORMAT
from terl_wrappers.rl.networks import GaussianEncoder, SquashedGaussianActor

POLICY_FORMAT = "terl-wrappers/policy"
#: The layout of ``model.pt`` that :func:`load_policy` reads (every policy file has said 1).
POLICY_VERSION = 1

_Layers = list[tuple[np.ndarray, np.ndarray]]
_NumpyLayers = tuple[_Layers | None, _Layers]
"""The encoder's layers (``None``: no encoder) and the actor's, as NumPy views."""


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
    check_format_version(path, state.get("version"), "policy file", POLICY_VERSION)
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
