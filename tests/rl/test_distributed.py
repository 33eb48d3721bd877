"""The process group's backend follows the device the tensors live on, not the machine."""

import pytest
import torch

from dydex.rl import distributed as dist
from dydex.rl.config import TrainConfig


def test_backend_follows_the_device_not_the_machine(monkeypatch):
    assert dist.backend_for("cpu") == "gloo"
    assert dist.backend_for("cuda") == "nccl" and dist.backend_for(torch.device("cuda", 1)) == "nccl"
    # A machine with CUDA training on the CPU still uses gloo: every tensor stays on the CPU.
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert dist.backend_for(dist.resolve_device("cpu")) == "gloo"


def test_a_bare_cuda_is_each_ranks_own_gpu(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 4)
    monkeypatch.setenv("LOCAL_RANK", "2")
    assert dist.resolve_device("cuda") == torch.device("cuda", 2)
    assert dist.resolve_device("cuda:0") == torch.device("cuda", 0)


def test_cuda_without_a_gpu_and_bad_devices_are_refused(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ValueError, match="TrainConfig.device is 'cuda' but torch sees no CUDA device"):
        dist.resolve_device("cuda")
    with pytest.raises(ValueError, match="TrainConfig.device must be a torch device"):
        TrainConfig(device="gpu0")


def test_single_process_setup_joins_no_group(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert dist.setup("cpu") == (0, 1)
    assert not dist.active()
    x = torch.arange(3.0)
    assert torch.equal(dist.allreduce_sum(x), x)
