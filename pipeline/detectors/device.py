"""Pick the torch device a detector trains or runs on, never silently falling back."""

from __future__ import annotations

import torch

__all__ = ["DEVICE_NAMES", "DeviceUnavailable", "resolve_device"]

#: The device names a config or the command line may give.
DEVICE_NAMES: tuple[str, ...] = ("auto", "cpu", "cuda")


class DeviceUnavailable(ValueError):
    """The requested device does not exist on this machine."""


def resolve_device(name: str) -> torch.device:
    """The torch device for ``name``.

    Parameters
    ----------
    name : {"auto", "cpu", "cuda"}
        ``"auto"`` is CUDA when a CUDA device is usable, else the CPU; ``"cpu"`` is the CPU;
        ``"cuda"`` is the first CUDA device and requires one.

    Raises
    ------
    DeviceUnavailable
        ``"cuda"`` on a machine without a usable CUDA device (never a silent CPU fallback).
    ValueError
        Any other name.
    """
    if name not in DEVICE_NAMES:
        raise ValueError(f"device must be one of {DEVICE_NAMES}, got {name!r}")
    if name == "cpu":
        return torch.device("cpu")
    available = torch.cuda.is_available()
    if name == "cuda" and not available:
        raise DeviceUnavailable(
            "CUDA was requested but this machine has no usable CUDA device "
            f"(torch {torch.__version__}, built with CUDA: {torch.version.cuda or 'no'}); "
            "use device 'cpu' or 'auto'"
        )
    return torch.device("cuda", 0) if available else torch.device("cpu")
