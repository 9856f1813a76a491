"""How one optimisation step runs on its device: precision, memory format, optimiser kernel.

:class:`StepOptions` is the part of :class:`training.loop.TrainConfig` that changes how a step is
computed, not what it computes:

* ``precision``: ``fp32``, or ``bf16`` (the forward pass under ``torch.autocast`` with bfloat16 on the
  run's device, CPU or CUDA; the loss, the gradients' accumulation into the fp32 weights and the
  optimiser stay fp32). bf16 rounds activations to 8 mantissa bits: it is a different computation, opt-in;
* ``channels_last``: the patches ``(B, 3, P, P)`` are handed to the network in channels-last memory
  order (the weights stay contiguous; the convolutions follow the input's order). The same function up
  to floating-point summation order;
* ``fused_adam``: Adam's update as one fused kernel per device (``torch.optim.Adam(fused=True)``); the
  same update up to rounding.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable
from dataclasses import dataclass

import torch

PRECISIONS = ("fp32", "bf16")


class StepOptionError(ValueError):
    """An unknown precision, or one the device cannot run."""


@dataclass(frozen=True)
class StepOptions:
    """Precision (``fp32`` | ``bf16``), channels-last input, fused Adam (module docstring)."""

    precision: str = "fp32"
    channels_last: bool = False
    fused_adam: bool = False

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise StepOptionError(f"unknown precision {self.precision!r}; known: {list(PRECISIONS)}")


def check_device(options: StepOptions, device: torch.device) -> None:
    """:class:`StepOptionError` when ``device`` cannot run ``options.precision`` (bf16 on a CUDA GPU without it)."""
    if options.precision == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise StepOptionError(f"--precision bf16: {torch.cuda.get_device_name(device)} has no bfloat16 support")


def autocast(options: StepOptions, device: torch.device) -> contextlib.AbstractContextManager[object]:
    """The context the forward pass runs in: bf16 autocast on ``device``'s type, or nothing for fp32."""
    if options.precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def network_input(patches: torch.Tensor, options: StepOptions, device: torch.device) -> torch.Tensor:
    """Patches ``(B, 3, P, P)`` on ``device``, in channels-last order when ``options.channels_last``."""
    x = patches.to(device, non_blocking=True)
    return x.contiguous(memory_format=torch.channels_last) if options.channels_last else x


def adam(params: Iterable[torch.nn.Parameter], lr: float, options: StepOptions) -> torch.optim.Adam:
    """Adam at learning rate ``lr``, fused when ``options.fused_adam``."""
    if options.fused_adam:
        return torch.optim.Adam(params, lr=lr, fused=True)
    return torch.optim.Adam(params, lr=lr)
