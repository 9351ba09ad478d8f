"""The one device choice of the toolkit: the ``--device`` names and the torch device each is.

Every command and API function that runs torch takes a device name and turns it into a
``torch.device`` here, so ``auto`` means the same thing everywhere. torch is imported on the
first call only (the command line imports this module without loading torch).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .errors import NerfLocBenchError

if TYPE_CHECKING:
    import torch

#: The choices of every command's ``--device`` (default ``auto``). The Python API also takes
#: any other torch device name, e.g. ``cuda:1``.
DEVICE_CHOICES = ("auto", "cpu", "cuda")


def resolve_device(name: str = "auto", local_rank: int = 0) -> torch.device:
    """The torch device a device name asks for.

    Args:
        name: ``auto`` (CUDA when available, else CPU), ``cpu``, ``cuda`` or any torch device
            name (``cuda:1``, ``mps``, ...).
        local_rank: the process's local rank under a distributed run (``LOCAL_RANK``): the
            CUDA device that ``auto`` and ``cuda`` (without an index) pick.

    Raises:
        NerfLocBenchError (one line): an unknown name, or a CUDA / MPS device that this
        machine does not have.
    """
    import torch

    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise NerfLocBenchError(f"unknown device {name!r}; choose from "
                                f"{', '.join(DEVICE_CHOICES)} or a torch device such as "
                                f"'cuda:1'") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise NerfLocBenchError(f"device {name!r} asked for but no CUDA device is available")
        if device.index is None:
            device = torch.device("cuda", int(local_rank))
        if device.index >= torch.cuda.device_count():
            raise NerfLocBenchError(f"device {str(device)!r} asked for but this machine has "
                                    f"{torch.cuda.device_count()} CUDA device(s)")
    elif device.type == "mps" and not torch.backends.mps.is_available():
        raise NerfLocBenchError(f"device {name!r} asked for but MPS is not available")
    return device


__all__ = ["DEVICE_CHOICES", "resolve_device"]
