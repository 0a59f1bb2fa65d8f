"""Torch's set-up for a run: its seed, CPU threads, denormal floats and device."""

from __future__ import annotations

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
    if args.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {args.device}: CUDA is not available here")
    return device
