"""Run by torchrun in test_trainer: two ranks train briefly, then dump their parameters."""

import sys
from pathlib import Path

import torch

from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.rl.config import MAPPOConfig, TrainConfig
from dydex.rl.trainer import Trainer

out = Path(sys.argv[1])
cfg = TrainConfig(
    env=EnvConfig(
        num_envs=4, objects="cube", num_threads=1, randomization=RandomizationConfig(enabled=False)
    ),
    algo=MAPPOConfig(hidden=(16, 16), epochs=2, minibatch_size=32, rollout_steps=8, lambda_reg=0.0),
    iterations=2,
    log_dir=out,
    run_name="dist",
    torch_threads=1,
)
trainer = Trainer(cfg)
trainer.train()
state = {f"{a}.{k}": v for a, ag in trainer.algorithm.agents.items() for k, v in ag.state_dict().items()}
torch.save(state, out / f"rank{trainer.rank}.pt")
torch.save(torch.as_tensor(trainer._obs["thrower"]), out / f"obs{trainer.rank}.pt")
