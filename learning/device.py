"""Where the networks run: `--device auto|cpu|cuda[:N]`, resolved once per command.

Everything the learner computes follows from the agent's device (networks, target networks,
batches); checkpoints are written with CPU tensors so a run trained on a GPU evaluates on a
CPU and back. The simulator, the masks and the replay stay on the CPU.
"""

from __future__ import annotations

import re

import torch

DEVICE_HELP = "auto (CUDA when available) | cpu | cuda | cuda:N"


class DeviceError(ValueError):
    """A --device this machine cannot give; the message says what it has."""


def resolve_device(name: str = "auto") -> torch.device:
    name = name.strip().lower()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    match = re.fullmatch(r"cuda(?::(\d+))?", name)
    if match is None:
        raise DeviceError(f"unknown --device {name!r}; choose one of: {DEVICE_HELP}")
    if not torch.cuda.is_available():
        build = torch.__version__
        why = (
            "this PyTorch is a CPU build; install the CUDA build (scripts/install.sh does on a "
            "machine with nvidia-smi)"
            if torch.version.cuda is None
            else "no CUDA device is visible (driver, CUDA_VISIBLE_DEVICES?)"
        )
        raise DeviceError(f"--device {name}: no CUDA here (torch {build}: {why}); use cpu")
    index = int(match.group(1) or 0)
    count = torch.cuda.device_count()
    if index >= count:
        raise DeviceError(f"--device {name}: this machine has {count} CUDA device(s)")
    return torch.device("cuda", index)


def describe(device: torch.device) -> str:
    """The device as a person reads it: "cpu" or "cuda:0 (NVIDIA H100 80GB HBM3)"."""
    if device.type != "cuda":
        return device.type
    index = torch.cuda.current_device() if device.index is None else device.index
    return f"cuda:{index} ({torch.cuda.get_device_name(index)})"


def to_cpu(state):
    """A state dict (nested dicts/lists of tensors) with every tensor on the CPU."""
    if isinstance(state, torch.Tensor):
        return state.detach().cpu()
    if isinstance(state, dict):
        return {k: to_cpu(v) for k, v in state.items()}
    if isinstance(state, list | tuple):
        return type(state)(to_cpu(v) for v in state)
    return state
