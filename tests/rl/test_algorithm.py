"""The algorithm interface: a learner is chosen by name, recorded in its checkpoint, and the
single-agent ablation runs through SingleAgentHandoverEnv with no branch in the trainer or eval."""

import torch

from dydex.envs.config import EnvConfig, RandomizationConfig
from dydex.envs.single_agent import SingleAgentHandoverEnv
from dydex.eval.evaluate import PolicyPair, load_algorithm
from dydex.rl.algorithm import learning_env, register_algorithm
from dydex.rl.config import MAPPOConfig, TrainConfig
from dydex.rl.trainer import Trainer


def tiny(tmp_path, **kw) -> TrainConfig:
    env = EnvConfig(
        num_envs=4, objects="cube", num_threads=1, randomization=RandomizationConfig(enabled=False)
    )
    base = {"env": env, "iterations": 1, "log_dir": tmp_path, "checkpoint_every": 1, "torch_threads": 1}
    return TrainConfig(**(base | kw))


class StillLearner:
    """A learner that holds every arm still: the smallest `Algorithm`, in one place."""

    def __init__(self, env, cfg, device="cpu", **_) -> None:
        self.dims = {a: env.action_spaces[a].shape[0] for a in env.possible_agents}
        self.recorded = {"still": True}
        self.steps = self.updates = 0

    def act(self, obs, state):
        return {a: torch.zeros(len(state), d) for a, d in self.dims.items()}

    def process_step(self, rewards, terminated, truncated, next_state):
        self.steps += 1

    def update(self):
        self.updates += 1
        return {"losses/still/steps": float(self.steps)}

    def state_dict(self):
        return {"agents": {a: {} for a in self.dims}, "optimizers": {}, "steps": self.steps}

    def load_state_dict(self, state):
        self.steps = state["steps"]

    def warm_start(self, agents, names=()):
        pass

    def modules(self):
        return []

    def policy(self):
        return None


def test_a_new_learner_is_one_registration(tmp_path):
    register_algorithm("still", StillLearner)
    cfg = tiny(tmp_path, iterations=2, run_name="still", algo=MAPPOConfig(algo="still", lambda_reg=0.0))
    trainer = Trainer(cfg)
    run = trainer.train()
    assert trainer.algorithm.updates == 2 and trainer.algorithm.steps == 2 * cfg.algo.rollout_steps
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    assert ckpt["algorithm"] == "still" and ckpt["steps"] == 2 * cfg.algo.rollout_steps
    assert (run / "config.json").read_text().count('"still": true') == 1


def test_the_single_agent_ablation_learns_through_the_single_agent_env(tmp_path):
    algo = MAPPOConfig(
        hidden=(16, 16), epochs=1, minibatch_size=64, rollout_steps=8, lambda_reg=0.0, algo="ppo"
    )
    trainer = Trainer(tiny(tmp_path, iterations=1, run_name="ppo", algo=algo))
    assert isinstance(trainer.view, SingleAgentHandoverEnv) and trainer.view.env is trainer.env
    assert learning_env("mappo", trainer.env) is trainer.env
    run = trainer.train()
    ckpt = torch.load(run / "checkpoint.pt", weights_only=False)
    assert ckpt["algorithm"] == "ppo" and set(ckpt["agents"]) == {"agent"}
    # The evaluator rebuilds the learner by the recorded name and acts on the task's agents.
    env = trainer.env
    pair = PolicyPair(run, env)
    assert pair.algo == "ppo" and pair.thrower_agent == "agent"
    actions, thrower = pair.act(env, env.reset(seed=0))
    assert set(actions) == {"thrower", "catcher"} and actions["thrower"].shape == (env.num_envs, 13)
    assert thrower.loc.shape == (env.num_envs, 13)
    algorithm, view = load_algorithm(run, env)
    assert set(algorithm.agents) == {"agent"} and isinstance(view, SingleAgentHandoverEnv)
