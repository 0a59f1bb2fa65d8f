"""Dual ascent: the step of a scalar dual variable, and TERL's alpha under a budget of bits.

A constraint's weight (SAC's temperature, RPC's lambda, TERL's alpha) is learned as its log, by
one optimizer step on the loss ``-log weight * gap`` per update, where ``gap`` is how far the
constraint is exceeded (:func:`dual_step`). TERL's alpha holds a target number of bits per step
that way within :data:`ALPHA_BOUNDS` (:class:`AlphaDualAscent`), the same for the wrappers'
trainer (``target_bits=``) and for ``sac_terl.py --autotune-alpha``.
"""

from __future__ import annotations

import math

import torch

#: Bounds of alpha under dual ascent.
ALPHA_BOUNDS = (1e-8, 1.0)
#: The clamp of ``log alpha`` after every dual step: the logs of :data:`ALPHA_BOUNDS`.
LOG_ALPHA_BOUNDS = (math.log(ALPHA_BOUNDS[0]), math.log(ALPHA_BOUNDS[1]))
#: Relative slack with which alpha is checked against :data:`ALPHA_BOUNDS` (by the wrappers'
#: config, their ``alpha`` setter and loading). ``log alpha`` is a float32 tensor: its clamp at
#: ``log 1e-8`` holds alpha at 9.999997e-09, and float32 rounding moves alpha by up to about 1e-6
#: of itself near 1e-8. Every alpha that dual ascent reaches is within the slack.
ALPHA_BOUNDS_RTOL = 1e-5
#: Largest ``|target_bits|`` (bits per step) accepted. The sharpest predictor costs about -5.9
#: bits per action dimension (its log std bound -5) and an uninformed one a few bits, so no task
#: needs a budget a million bits from zero. Far larger targets only break the float32 dual step:
#: its squared gradient (the gap in bits) overflows from about 1.8e19 and freezes alpha, and the
#: gap itself overflows beyond 3.4e38 and makes alpha NaN.
TARGET_BITS_LIMIT = 1e6


def dual_step(optimizer: torch.optim.Optimizer, parameter: torch.Tensor, gap: torch.Tensor) -> None:
    """One optimizer step on the loss ``-parameter * gap`` of a scalar dual variable.

    SAC's temperature (``log beta``, gap ``mean(log pi) + target entropy``), TERL's alpha and
    RPC's lambda (gap: the constraint's excess) all minimize such a loss. Its gradient is
    ``-gap``, so it is set directly: a backward pass through a one-parameter graph costs more
    than the optimizer step.

    Args:
        optimizer: The optimizer that holds ``parameter``.
        parameter: The scalar to update, e.g. ``log_temperature``.
        gap: The loss's slope, without gradient (``detach`` it).

    Example:
        >>> log_alpha = torch.zeros((), requires_grad=True)
        >>> optimizer = torch.optim.Adam([log_alpha], lr=0.1)
        >>> dual_step(optimizer, log_alpha, torch.tensor(2.0))  # over budget: alpha grows
        >>> log_alpha.detach()
        tensor(0.1000)
    """
    parameter.grad = -gap
    optimizer.step()


def alpha_within_bounds(alpha: float) -> bool:
    """Whether ``alpha`` is in :data:`ALPHA_BOUNDS` up to :data:`ALPHA_BOUNDS_RTOL` (as every
    alpha that dual ascent reaches is)."""
    low, high = ALPHA_BOUNDS
    return low * (1 - ALPHA_BOUNDS_RTOL) <= alpha <= high * (1 + ALPHA_BOUNDS_RTOL)


def alpha_bounds_text() -> str:
    """:data:`ALPHA_BOUNDS` and their slack, in words for error messages."""
    low, high = ALPHA_BOUNDS
    return f"[{low:g}, {high:g}] (ALPHA_BOUNDS, up to a relative {ALPHA_BOUNDS_RTOL:g})"


def target_bits_within_limit(bits: float) -> bool:
    """Whether ``bits`` is a target that dual ascent can hold: finite, with
    ``|bits| <= TARGET_BITS_LIMIT``."""
    return math.isfinite(bits) and abs(bits) <= TARGET_BITS_LIMIT


class AlphaDualAscent:
    """TERL's alpha by dual ascent: ``log alpha`` grows while the actions cost more than
    ``target_bits`` bits per step and shrinks while they cost less, within
    :data:`ALPHA_BOUNDS`.

    The caller makes ``log_alpha`` and its optimizer (both belong in its checkpoints) and reads
    alpha from ``log_alpha`` in the arithmetic its losses use: the wrappers' trainer as a
    Python float, ``sac_terl.py`` as a tensor on its device.

    Args:
        log_alpha: The scalar tensor that is learned, with ``requires_grad``.
        optimizer: The optimizer that holds ``log_alpha``.
        target_bits: Bits per step (``-log2 q``) to hold.

    Attributes:
        log_alpha: The learned scalar, as given.
        optimizer: Its optimizer, as given.
        target_bits: The target, as a Python float.

    Raises:
        ValueError: If ``target_bits`` is not finite or beyond :data:`TARGET_BITS_LIMIT`.

    Example:
        >>> log_alpha = torch.tensor(-0.05, requires_grad=True)
        >>> optimizer = torch.optim.Adam([log_alpha], lr=0.1)
        >>> dual = AlphaDualAscent(log_alpha, optimizer, target_bits=2.0)
        >>> dual.step(5.0)  # 3 bits per step over the target: alpha grows, up to its bound 1
        >>> log_alpha.exp().item()
        1.0
    """

    def __init__(
        self, log_alpha: torch.Tensor, optimizer: torch.optim.Optimizer, target_bits: float
    ) -> None:
        if not target_bits_within_limit(target_bits):
            raise ValueError(
                f"target_bits must be finite with |target_bits| <= {TARGET_BITS_LIMIT:g} "
                f"(TARGET_BITS_LIMIT), got {target_bits}"
            )
        self.log_alpha = log_alpha
        self.optimizer = optimizer
        self.target_bits = float(target_bits)

    def step(self, bits: float | torch.Tensor) -> None:
        """One dual step on the loss ``-log alpha * (bits - target_bits)``, then the clamp.

        Args:
            bits: The bits per step just measured: a Python float, or a scalar tensor without
                gradient on ``log_alpha``'s device. The gap is taken in ``bits``' own arithmetic
                (float64 for a float) and then given ``log_alpha``'s dtype.
        """
        gap = bits - self.target_bits
        gap = torch.as_tensor(gap, dtype=self.log_alpha.dtype, device=self.log_alpha.device)
        dual_step(self.optimizer, self.log_alpha, gap)
        with torch.no_grad():
            self.log_alpha.clamp_(*LOG_ALPHA_BOUNDS)

    def set_alpha(self, alpha: float) -> None:
        """Set ``log alpha`` to ``log(alpha)``, clamped: an alpha within the slack past a bound
        (:data:`ALPHA_BOUNDS_RTOL`) leaves ``log alpha`` where the clamp holds it."""
        with torch.no_grad():
            self.log_alpha.fill_(math.log(alpha)).clamp_(*LOG_ALPHA_BOUNDS)
