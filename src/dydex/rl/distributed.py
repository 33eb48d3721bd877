"""Data-parallel training with torch.distributed, launched by torchrun.

Each process (rank) steps its own envs with its own seed; gradients are averaged across ranks
before every optimiser step and the running normalisers fold in the global batch moments, so the
replicas' parameters stay identical. Backend: gloo on CPU, nccl on GPU. Across machines, use
torchrun's usual rendezvous flags (`--nnodes`, `--node-rank`, `--rdzv-endpoint`).
Without torchrun's environment (RANK, WORLD_SIZE) everything runs as a single process.
"""

from __future__ import annotations

import os
from collections.abc import Iterable

import torch
import torch.distributed as tdist


def setup() -> tuple[int, int]:
    """Join the process group if launched by torchrun. Returns (rank, world_size)."""
    if "WORLD_SIZE" not in os.environ or int(os.environ["WORLD_SIZE"]) <= 1:
        return 0, 1
    if not tdist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        tdist.init_process_group(backend=backend)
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
    """Sum of a tensor across ranks (a new tensor)."""
    out = tensor.clone()
    if active():
        tdist.all_reduce(out, op=tdist.ReduceOp.SUM)
    return out
