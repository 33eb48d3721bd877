"""Data-parallel training with torch.distributed, launched by torchrun.

Each process (rank) steps its own envs with its own seed; gradients are averaged across ranks
before every optimiser step and the running normalisers fold in the global batch moments, so the
replicas' parameters stay identical. Backend: from the device the tensors actually live on
(`TrainConfig.device`): nccl for "cuda" (each rank on GPU LOCAL_RANK unless the device names
one), gloo for "cpu", whatever the machine has. Across machines, use torchrun's usual rendezvous
flags (`--nnodes`, `--node-rank`, `--rdzv-endpoint`). Without torchrun's environment (RANK,
WORLD_SIZE) everything runs as a single process.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

import torch
import torch.distributed as tdist

_COMM_DEVICE = torch.device("cpu")
"""Where the collectives' tensors must be (the process group's device)."""


def backend_for(device: str | torch.device) -> str:
    """The torch.distributed backend for tensors on `device`: nccl for CUDA, gloo otherwise."""
    return "nccl" if torch.device(device).type == "cuda" else "gloo"


def resolve_device(device: str | torch.device) -> torch.device:
    """`device` as this process uses it: a bare "cuda" becomes this rank's GPU (LOCAL_RANK).
    Raises ValueError when CUDA is asked for and torch sees none."""
    dev = torch.device(device)
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"TrainConfig.device is {str(device)!r} but torch sees no CUDA device")
        if dev.index is None:
            dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)) % torch.cuda.device_count())
    return dev


def setup(device: str | torch.device = "cpu") -> tuple[int, int]:
    """Join the process group if launched by torchrun, with the backend of `device`. Returns
    (rank, world_size)."""
    global _COMM_DEVICE
    dev = resolve_device(device)
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    _COMM_DEVICE = dev
    if "WORLD_SIZE" not in os.environ or int(os.environ["WORLD_SIZE"]) <= 1:
        return 0, 1
    if not tdist.is_initialized():
        tdist.init_process_group(backend=backend_for(dev))
    return tdist.get_rank(), tdist.get_world_size()


def active() -> bool:
    return tdist.is_available() and tdist.is_initialized() and tdist.get_world_size() > 1


def broadcast_parameters(modules: Iterable[torch.nn.Module]) -> None:
    """Copy rank 0's parameters and buffers to every rank."""
    if not active():
        return
    for module in modules:
        for tensor in list(module.parameters()) + list(module.buffers()):
            tdist.broadcast(tensor.data, src=0)


def allreduce_mean_grads(parameters: Iterable[torch.nn.Parameter]) -> None:
    """Average gradients across ranks, in one flat buffer."""
    params = [p for p in parameters if p.grad is not None]
    if not params or not active():
        return
    flat = torch.cat([p.grad.reshape(-1) for p in params])
    tdist.all_reduce(flat, op=tdist.ReduceOp.SUM)
    flat /= tdist.get_world_size()
    offset = 0
    for p in params:
        n = p.grad.numel()
        p.grad.copy_(flat[offset : offset + n].view_as(p.grad))
        offset += n


def allreduce_sum(tensor: torch.Tensor) -> torch.Tensor:
    """Sum of a tensor across ranks (a new tensor, on the input's device; the collective runs on the
    process group's device, which nccl requires to be the GPU)."""
    out = tensor.clone()
    if active():
        comm = out.to(_COMM_DEVICE)
        tdist.all_reduce(comm, op=tdist.ReduceOp.SUM)
        out = comm.to(tensor.device)
    return out
