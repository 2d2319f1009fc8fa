"""The learner stage: goal-conditioned DDPG as in baselines' HER.

Actor and critic see (normalised observation, normalised goal). The critic regresses on
r + gamma * Q'(o', g, pi'(o', g)), clipped to [-1/(1-gamma), 0], the range of returns of a
-1/0 sparse reward; the actor maximises Q with an L2 penalty on its (scaled) actions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from pggbench.normalizer import Normalizer
from pggbench.replay import Batch


def mlp(sizes: list[int], out_activation: nn.Module | None = None) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if out_activation is not None:
        layers.append(out_activation)
    return nn.Sequential(*layers)


PRECISIONS = ("fp32", "bf16")


@dataclass
class UpdateStats:
    critic_loss: float
    actor_loss: float
    mean_q: float


class DDPG:
    def __init__(self, obs_dim: int, goal_dim: int, action_dim: int, action_max: float,
                 hidden: list[int], lr_actor: float, lr_critic: float, gamma: float,
                 polyak: float, action_l2: float, clip_obs: float, norm_eps: float,
                 norm_clip: float, device: str = "cpu", precision: str = "fp32"):
        self.device = torch.device(device)
        if precision not in PRECISIONS:
            raise ValueError(f"unknown precision '{precision}'; valid: {', '.join(PRECISIONS)}")
        # bf16 autocast: matmuls in bfloat16 (AMX/tensor cores), weights and Adam in fp32
        self.autocast = precision == "bf16"
        self.action_max, self.gamma, self.polyak, self.action_l2 = action_max, gamma, polyak, action_l2
        self.clip_obs = clip_obs
        self.clip_return = 1.0 / (1.0 - gamma)
        self.obs_normalizer = Normalizer(obs_dim, norm_eps, norm_clip)
        self.goal_normalizer = Normalizer(goal_dim, norm_eps, norm_clip)
        inputs = obs_dim + goal_dim
        self.actor = mlp([inputs, *hidden, action_dim], nn.Tanh()).to(self.device)
        self.critic = mlp([inputs + action_dim, *hidden, 1]).to(self.device)
        self.actor_target = mlp([inputs, *hidden, action_dim], nn.Tanh()).to(self.device)
        self.critic_target = mlp([inputs + action_dim, *hidden, 1]).to(self.device)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        for net in (self.actor_target, self.critic_target):
            net.requires_grad_(False)
        # fused: one kernel for all parameters instead of a dozen small ops per tensor
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=lr_actor, fused=True)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=lr_critic,
                                                 fused=True)

    def _inputs(self, observations: np.ndarray, goals: np.ndarray) -> torch.Tensor:
        o = self.obs_normalizer.normalize(np.clip(observations, -self.clip_obs, self.clip_obs))
        g = self.goal_normalizer.normalize(goals)
        return torch.from_numpy(np.concatenate([o, g], axis=-1)).to(self.device)

    @torch.no_grad()
    def act(self, observations: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Deterministic actions for a batch of (observation, goal), always in fp32."""
        return self.actor(self._inputs(observations, goals)).cpu().numpy() * self.action_max

    def update(self, batch: Batch) -> UpdateStats:
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.autocast):
            return self._update(batch)

    def _update(self, batch: Batch) -> UpdateStats:
        x = self._inputs(batch.observations, batch.goals)
        x_next = self._inputs(batch.next_observations, batch.goals)
        actions = torch.from_numpy(batch.actions / self.action_max).to(self.device)
        rewards = torch.from_numpy(batch.rewards).to(self.device).unsqueeze(-1)

        with torch.no_grad():
            next_actions = self.actor_target(x_next)
            q_next = self.critic_target(torch.cat([x_next, next_actions], dim=-1)).float()
            y = (rewards + self.gamma * q_next).clamp_(-self.clip_return, 0.0)
        q = self.critic(torch.cat([x, actions], dim=-1)).float()
        critic_loss = (q - y).pow(2).mean()
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_optimizer.step()

        pi = self.actor(x)
        # the actor's gradient flows through the critic's activations, not into its weights:
        # freezing them skips a third of the critic's backward matmuls
        self.critic.requires_grad_(False)
        q_pi = self.critic(torch.cat([x, pi], dim=-1)).float()
        actor_loss = -q_pi.mean() + self.action_l2 * pi.float().pow(2).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.critic.requires_grad_(True)
        self.actor_optimizer.step()
        return UpdateStats(critic_loss.item(), actor_loss.item(), q.mean().item())

    @torch.no_grad()
    def update_targets(self) -> None:
        for net, target in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
            for p, p_target in zip(net.parameters(), target.parameters()):
                p_target.mul_(self.polyak).add_(p, alpha=1.0 - self.polyak)

    def state_dict(self) -> dict:
        nets = ("actor", "critic", "actor_target", "critic_target", "actor_optimizer",
                "critic_optimizer")
        state = {name: getattr(self, name).state_dict() for name in nets}
        state["obs_normalizer"] = self.obs_normalizer.state_dict()
        state["goal_normalizer"] = self.goal_normalizer.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        for name, value in state.items():
            getattr(self, name).load_state_dict(value)
