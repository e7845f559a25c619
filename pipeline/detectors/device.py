"""Pick the torch device a detector trains or runs on, never silently falling back."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import torch

__all__ = [
    "DEVICE_NAMES",
    "THREADS_ENV",
    "DeviceUnavailable",
    "resolve_device",
    "resolve_threads",
    "torch_threads",
]

#: Environment variable with the default number of CPU threads torch uses to train or detect.
THREADS_ENV = "ARBORIST_TORCH_THREADS"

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


def resolve_threads(num_threads: int | None) -> int | None:
    """The CPU thread count to use: ``num_threads``, else ``$ARBORIST_TORCH_THREADS``, else None
    (torch's own default, one thread per core).

    On a shared or loaded CPU one thread is often much faster than several (the threads of one
    convolution wait for each other while other processes hold the cores).

    Raises
    ------
    ValueError
        ``num_threads`` or the variable is not an integer >= 1.
    """
    if num_threads is None:
        raw = os.environ.get(THREADS_ENV, "").strip()
        if not raw:
            return None
        try:
            num_threads = int(raw)
        except ValueError:
            raise ValueError(f"{THREADS_ENV} must be an integer >= 1, got {raw!r}") from None
        where = THREADS_ENV
    else:
        where = "num_threads"
    if isinstance(num_threads, bool) or not isinstance(num_threads, int) or num_threads < 1:
        raise ValueError(f"{where} must be an integer >= 1, got {num_threads!r}")
    return num_threads


@contextlib.contextmanager
def torch_threads(num_threads: int | None) -> Iterator[int]:
    """Run the block with :func:`resolve_threads` ``(num_threads)`` torch CPU threads (no change
    when that is None); the previous count is restored afterwards. Yields the count in force."""
    before = torch.get_num_threads()
    wanted = resolve_threads(num_threads)
    if wanted is None:
        yield before
        return
    torch.set_num_threads(wanted)
    try:
        yield wanted
    finally:
        torch.set_num_threads(before)
