"""Human-regularised MAPPO (paper Algorithm 1, Eq. 11-14) with per-agent actors and critics.

CTDE: each agent's actor sees its own observation, each agent's critic the global state. The
update follows the details that decide MAPPO's results (Yu et al. 2022): value normalisation
(critics regress normalised returns), advantage normalisation per minibatch, clipped value loss,
gradient-norm clipping, several epochs of shuffled minibatches over one rollout (one agent's
step: `rl.ppo`).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
from torch import nn

from dydex.envs.layout import AGENTS
from dydex.policies.networks import Critic, GaussianActor, block_diagonal
from dydex.rl.config import MAPPOConfig
from dydex.rl.ppo import Batch, compute_advantages, update


@dataclass(frozen=True)
class AgentSpec:
    """Dimensions of one learning agent."""

    name: str
    obs_dim: int
    act_dim: int
    state_dim: int


class Agent(nn.Module):
    """One agent's actor, critic and optimiser."""

    def __init__(self, spec: AgentSpec, cfg: MAPPOConfig) -> None:
        super().__init__()
        self.spec = spec
        hidden = cfg.hidden_of(spec.name)
        self.actor = GaussianActor(spec.obs_dim, spec.act_dim, hidden, cfg.init_std)
        self.critic = Critic(spec.state_dim, hidden)
        # With a trust region the actor's learning rate adapts on its own (`MAPPOConfig.desired_kl`).
        groups = [{"params": list(self.actor.parameters())}, {"params": list(self.critic.parameters())}]
        self.optimizer = torch.optim.Adam(groups if cfg.desired_kl > 0 else self.parameters(), lr=cfg.lr)


# ---------------------------------------------------------------------------- the Algorithm


def _to_cpu(tree):
    """A state dict (nested dicts and lists of tensors) with every tensor on the CPU."""
    if isinstance(tree, torch.Tensor):
        return tree.cpu()
    if isinstance(tree, dict):
        return {k: _to_cpu(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return type(tree)(_to_cpu(v) for v in tree)
    return tree


class ActorPolicy:
    """The actors of a `MAPPO`, acting on raw observations (`Policy`)."""

    def __init__(self, actors: dict[str, GaussianActor]) -> None:
        self.actors = actors
        self.agents = tuple(actors)

    def distributions(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.distributions.Normal]:
        return {a: actor.distribution(obs[a]) for a, actor in self.actors.items()}


class MAPPO:
    """Human-regularised MAPPO (Algorithm 1) as an `rl.algorithm.Algorithm`: one actor-critic
    `Agent` per agent of the env it learns on (two for the task, one for the single-agent view).

    Args:
        env: the learning env (`possible_agents`, per-agent spaces, `state_space`, `layout`,
            `thrower_part`: the agent and action entries pi* regularises).
        cfg: hyperparameters; `human_policy` and `lambda_reg` set the regularisation (Eq. 13).
        device: torch device of the networks and the rollout.
        generator: CPU generator of the action samples, the advantage noise and the minibatches.
        say: prints a note (rank 0's stdout).
        reduce: sums a tensor across processes (normalisers); allreduce: averages gradients.
    """

    name = "mappo"

    def __init__(
        self,
        env,
        cfg: MAPPOConfig,
        device: torch.device | str = "cpu",
        generator: torch.Generator | None = None,
        say=print,
        reduce=None,
        allreduce=None,
    ) -> None:
        self.cfg, self.device = cfg, torch.device(device)
        self.generator = generator if generator is not None else torch.Generator()
        self.reduce, self.allreduce = reduce, allreduce
        state_dim = env.state_space.shape[0]
        unknown = sorted(set(cfg.agent_hidden) - set(env.possible_agents))
        if unknown:
            raise ValueError(
                f"MAPPOConfig.agent_hidden names {unknown}; "
                f"this run's agents are {sorted(env.possible_agents)}"
            )
        self.agents = {
            a: Agent(
                AgentSpec(a, env.observation_spaces[a].shape[0], env.action_spaces[a].shape[0], state_dim),
                cfg,
            ).to(self.device)
            for a in env.possible_agents
        }
        self.layout = env.layout
        self.thrower_agent, self.thrower_part = env.thrower_part
        self.human = None
        self.lambda_reg = cfg.lambda_reg
        if cfg.lambda_reg > 0 and cfg.human_policy is None:
            # Never silently off: the paper's method is regularised (Eq. 13).
            raise ValueError(
                f"MAPPOConfig.lambda_reg is {cfg.lambda_reg} but no pi* is given: pass "
                "--algo.human-policy PATH (written by `dydex bc dagger`; the committed one is "
                "checkpoints/human/policy.pt) or turn the regularisation off with --algo.lambda-reg 0"
            )
        if cfg.lambda_reg > 0:
            from dydex.checkpoints import locate
            from dydex.policies.human import load_human_policy

            found = locate(cfg.human_policy, "MAPPOConfig.human_policy")
            self.human = load_human_policy(found).to(self.device)
        self.recorded = {"lambda_reg_effective": self.lambda_reg}
        self.updates = 0
        """Updates done (the critic warm-up counts them)."""
        self.anchors: dict[str, GaussianActor] = {}
        """The warm-started actors as they started (`MAPPOConfig.anchor_coef`), frozen."""
        self.frozen_norm: set[str] = set()
        """Agents whose actor's observation normaliser no longer updates (`freeze_warm_norm`)."""
        self._clear()

    def _clear(self) -> None:
        self._buf = {a: {"obs": [], "actions": [], "log_probs": []} for a in self.agents}
        self._steps: dict[str, list[torch.Tensor]] = {
            k: [] for k in ("states", "next_states", "rewards", "terminated", "truncated")
        }

    # ------------------------------------------------------------------ acting

    @torch.no_grad()
    def act(self, obs: dict[str, torch.Tensor], state: torch.Tensor) -> dict[str, torch.Tensor]:
        """Sample every agent's action, a = mu + sigma * eps; keep obs, action, log-prob and state."""
        actions = {}
        for a, agent in self.agents.items():
            d = agent.actor.distribution(obs[a])
            # Drawn on the CPU generator: the same samples on any device.
            noise = torch.randn(d.loc.shape, generator=self.generator).to(self.device)
            act = d.loc + d.scale * noise
            actions[a] = act
            buf = self._buf[a]
            buf["obs"].append(obs[a])
            buf["actions"].append(act)
            buf["log_probs"].append(d.log_prob(act).sum(-1))
        self._steps["states"].append(state)
        return actions

    def process_step(self, rewards, terminated, truncated, next_state) -> None:
        """The step's outcome; `next_state` is the terminal state where an episode ended (bootstrap)."""
        self._steps["next_states"].append(next_state)
        self._steps["rewards"].append(rewards)
        self._steps["terminated"].append(terminated)
        self._steps["truncated"].append(truncated)

    # ------------------------------------------------------------------ learning

    def update(self) -> dict[str, float]:
        """Normalisers, advantages (Eq. 14) and the PPO update (Eq. 11-13) of every agent, on the
        rollout since the last update; the rollout is then cleared."""
        cfg = self.cfg
        steps = {k: torch.stack(v) for k, v in self._steps.items()}
        states, next_states = steps["states"], steps["next_states"]
        out: dict[str, float] = {}
        for name, agent in self.agents.items():
            data = {k: torch.stack(v) for k, v in self._buf[name].items()}
            # Normalisers first (observations, states), so acting and learning use the same statistics.
            if name not in self.frozen_norm:
                agent.actor.obs_norm.update(data["obs"], self.reduce)
            agent.critic.state_norm.update(states, self.reduce)
            values, adv, returns = compute_advantages(
                agent,
                cfg,
                states,
                next_states,
                steps["rewards"],
                steps["terminated"].float(),
                steps["truncated"].float(),
                self.generator,
            )
            norm = agent.critic.value_norm
            norm.update(returns.reshape(-1, 1), self.reduce)
            with torch.no_grad():
                values_n = agent.critic(states.reshape(-1, states.shape[-1]))
            returns_n = norm(returns.reshape(-1, 1)).squeeze(-1)
            flat = lambda x: x.reshape(-1, *x.shape[2:])  # noqa: E731
            thrower = name == self.thrower_agent
            batch = Batch(
                obs=flat(data["obs"]),
                state=flat(states),
                actions=flat(data["actions"]),
                log_probs=flat(data["log_probs"]),
                values=values_n,
                returns=returns_n,
                advantages=flat(adv),
                human_obs=flat(self.layout.human_obs(states)) if thrower else None,
            )
            stats = update(
                agent,
                cfg,
                batch,
                self.generator,
                human_policy=self.human if thrower else None,
                lambda_reg=self.lambda_reg,
                human_dims=self.thrower_part,
                allreduce=self.allreduce,
                reduce=self.reduce,
                train_actor=self.updates >= cfg.critic_warmup,
                anchor=self.anchors.get(name),
                anchor_coef=self.anchor_weight(),
            )
            for k, v in stats.items():
                out[f"losses/{name}/{k}"] = v
            out[f"policy/{name}/std"] = agent.actor.log_std.exp().mean().item()
            out[f"policy/{name}/value_mean"] = values.mean().item()
        out["policy/anchor_coef"] = self.anchor_weight()
        self.updates += 1
        self._clear()
        return out

    def anchor_weight(self) -> float:
        """`anchor_coef` at this update: constant, or falling linearly to 0 over `anchor_decay`
        updates after the critic warm-up."""
        cfg = self.cfg
        if cfg.anchor_decay == 0:
            return cfg.anchor_coef
        done = max(self.updates - cfg.critic_warmup, 0)
        return cfg.anchor_coef * max(1.0 - done / cfg.anchor_decay, 0.0)

    # ------------------------------------------------------------------ state

    def state_dict(self) -> dict:
        """Networks, normalisers and optimisers, on the CPU whatever the device."""
        return {
            "agents": {a: _to_cpu(ag.state_dict()) for a, ag in self.agents.items()},
            "optimizers": {a: _to_cpu(ag.optimizer.state_dict()) for a, ag in self.agents.items()},
            "updates": self.updates,
            "anchors": {a: _to_cpu(actor.state_dict()) for a, actor in self.anchors.items()},
            "frozen_norm": sorted(self.frozen_norm),
        }

    def load_state_dict(self, state: dict) -> None:
        self.updates = int(state.get("updates", 0))
        self.frozen_norm = set(state.get("frozen_norm", ()))
        self.anchors = {}
        for a, actor_state in state.get("anchors", {}).items():
            self._set_anchor(a)
            self.anchors[a].load_state_dict(actor_state)
        for a, ag in self.agents.items():
            ag.load_state_dict(state["agents"][a])
            if "optimizers" in state:
                ag.optimizer.load_state_dict(state["optimizers"][a])

    def warm_start(self, agents: dict, names=()) -> None:
        if len(self.agents) == 1 and set(agents) == set(AGENTS):
            # One agent on both arms from a pair: the actor that acts as the pair does (its own critic).
            (single,) = self.agents
            actor = block_diagonal([agents[a] for a in AGENTS], prefix="actor.")
            agents = {single: self.agents[single].state_dict() | actor}
        if set(agents) != set(self.agents):
            have, want = sorted(agents), sorted(self.agents)
            raise ValueError(f"TrainConfig.init_from holds agents {have}, this run trains {want}")
        unknown = set(names) - set(self.agents)
        if unknown:
            raise ValueError(
                f"TrainConfig.init_agents must be among {sorted(self.agents)}, got {sorted(unknown)}"
            )
        for name, agent in self.agents.items():
            if not names or name in names:
                ours = agent.state_dict()
                for key, value in agents[name].items():
                    if key in ours and ours[key].shape != value.shape:
                        raise ValueError(
                            f"TrainConfig.init_from: its {name}'s {key} is {tuple(value.shape)}, this run's "
                            f"{tuple(ours[key].shape)}: give the run its network sizes (--algo.hidden, "
                            "--algo.agent-hidden)"
                        )
                agent.load_state_dict(agents[name])
                if self.cfg.warm_start_std > 0:
                    with torch.no_grad():
                        agent.actor.log_std.fill_(math.log(self.cfg.warm_start_std))
                if self.cfg.freeze_warm_norm:
                    self.frozen_norm.add(name)
                if self.cfg.anchor_coef > 0:
                    self._set_anchor(name)

    def _set_anchor(self, name: str) -> None:
        """A frozen copy of `name`'s actor as it is now, the anchor of its KL term."""
        anchor = copy.deepcopy(self.agents[name].actor).requires_grad_(False)
        self.anchors[name] = anchor.to(self.device)

    def modules(self) -> list[nn.Module]:
        return list(self.agents.values())

    def policy(self) -> ActorPolicy:
        return ActorPolicy({a: ag.actor for a, ag in self.agents.items()})
