"""Which torch device the keypoint model trains and runs on: ``perception.device``.

``"auto"`` is CUDA when ``torch.cuda.is_available()``, else the CPU; ``"cpu"`` and ``"cuda"``
(or a specific ``"cuda:N"``) ask for one. Asking for CUDA where torch sees none is an error, not
a silent fall-back to the CPU, so a run never takes hours where minutes were expected.
"""

from __future__ import annotations

import re

import torch

DEVICES = ("auto", "cpu", "cuda")
"""The names ``perception.device`` takes (and ``cuda:N`` for the N-th GPU)."""

_CUDA_INDEX = re.compile(r"cuda:(\d+)")


def resolve_device(name: str) -> torch.device:
    """The torch device ``name`` ("auto", "cpu", "cuda" or "cuda:N") stands for.

    Raises:
        ValueError: ``name`` is none of those, or it asks for CUDA (or a CUDA device index)
            that torch does not report on this machine.
    """
    if not isinstance(name, str) or (name not in DEVICES and not _CUDA_INDEX.fullmatch(name)):
        raise ValueError(
            f"perception.device must be 'auto' (CUDA when available, else CPU), 'cpu', 'cuda' or 'cuda:N', "
            f"got {name!r}."
        )
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise ValueError(
            f"perception.device={name} asks for CUDA, but torch reports no CUDA device on this machine "
            f"(torch {torch.__version__}, CUDA build {torch.version.cuda or 'none'}); "
            "set perception.device=cpu or perception.device=auto."
        )
    match = _CUDA_INDEX.fullmatch(name)
    if match and int(match.group(1)) >= torch.cuda.device_count():
        raise ValueError(
            f"perception.device={name} asks for CUDA device {match.group(1)}, but torch reports "
            f"{torch.cuda.device_count()} CUDA device(s) (cuda:0 ... cuda:{torch.cuda.device_count() - 1}); "
            "set perception.device=cuda, cpu or auto."
        )
    return torch.device(name)
