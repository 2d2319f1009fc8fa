"""The learner stage: goal-conditioned DDPG as in baselines' HER.

Actor and critic see (normalised observation, normalised goal). The critic regresses on
r + gamma * Q'(o', g, pi'(o', g)), clipped to [-1/(1-gamma), 0], the range of returns of a
-1/0 sparse reward; the actor maximises Q with an L2 penalty on its (scaled) actions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from pggbench.networks import MLP
from pggbench.normalizer import Normalizer
from pggbench.replay import Batch


PRECISIONS = ("fp32", "bf16")  # the learner's compute dtype; weights and Adam stay fp32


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
        self.action_max, self.gamma, self.polyak, self.action_l2 = action_max, gamma, polyak, action_l2
        self.clip_obs = clip_obs
        self.clip_return = 1.0 / (1.0 - gamma)
        self.obs_normalizer = Normalizer(obs_dim, norm_eps, norm_clip)
        self.goal_normalizer = Normalizer(goal_dim, norm_eps, norm_clip)
        inputs = obs_dim + goal_dim
        self.action_columns = slice(inputs, inputs + action_dim)  # of the critic's input
        self.actor = MLP([inputs, *hidden, action_dim], True, self.device, precision)
        self.critic = MLP([inputs + action_dim, *hidden, 1], False, self.device, precision)
        self.actor_target = MLP([inputs, *hidden, action_dim], True, self.device, precision)
        self.critic_target = MLP([inputs + action_dim, *hidden, 1], False, self.device, precision)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        # fused: one kernel over the network's one flat parameter tensor
        self.actor_optimizer = torch.optim.Adam([self.actor.params], lr=lr_actor, fused=True)
        self.critic_optimizer = torch.optim.Adam([self.critic.params], lr=lr_critic, fused=True)

    def _inputs(self, observations: np.ndarray, goals: np.ndarray) -> torch.Tensor:
        o = self.obs_normalizer.normalize(np.clip(observations, -self.clip_obs, self.clip_obs))
        g = self.goal_normalizer.normalize(goals)
        return torch.from_numpy(np.concatenate([o, g], axis=-1)).to(self.device)

    @torch.no_grad()
    def act(self, observations: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """Deterministic actions for a batch of (observation, goal), always in fp32."""
        return self.policy(goals)(observations)

    def policy(self, goals: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """act() for one batch of goals held fixed, as over an episode: the goals are normalised
        once and every call writes the observations into one input buffer. The same actions as
        act(), while the normalisers stay as they were (they change between collections only).
        """
        goals = self.goal_normalizer.normalize(goals)
        split = self.obs_normalizer.size
        inputs = np.empty((goals.shape[0], split + goals.shape[1]), np.float32)
        inputs[:, split:] = goals
        observed = inputs[:, :split]
        x = torch.from_numpy(inputs)  # shares the buffer

        def act(observations: np.ndarray) -> np.ndarray:
            np.clip(observations, -self.clip_obs, self.clip_obs, out=observed)
            self.obs_normalizer.normalize(observed, out=observed)
            return self.actor(x.to(self.device)).cpu().numpy() * self.action_max

        return act

    @torch.no_grad()
    def value(self, observations: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """V(o, g) = Q(o, g, pi(o, g)) for a batch, clipped to the returns' range
        [-1/(1-gamma), 0] (what HGG and MEGA weigh goals by)."""
        x = self._inputs(observations, goals)
        pi = self.actor(x)
        q = self.critic(torch.cat([x, pi], dim=-1))
        return q.clamp_(-self.clip_return, 0.0).squeeze(-1).cpu().numpy().astype(np.float64)

    @torch.no_grad()
    def update(self, batch: Batch) -> UpdateStats:
        """One critic step, then one actor step against the updated critic."""
        x = self._inputs(batch.observations, batch.goals)
        x_next = self._inputs(batch.next_observations, batch.goals)
        actions = torch.from_numpy(batch.actions / self.action_max).to(self.device)
        rewards = torch.from_numpy(batch.rewards).to(self.device).unsqueeze(-1)
        n = x.shape[0]

        next_actions, _ = self.actor_target.forward(x_next)
        q_next, _ = self.critic_target.forward(torch.cat([x_next, next_actions], dim=-1))
        y = (rewards + self.gamma * q_next).clamp_(-self.clip_return, 0.0)

        # critic: mean (Q(o, g, a) - y)^2
        q, critic_inputs = self.critic.forward(torch.cat([x, actions], dim=-1))
        td = q - y
        self.critic.backward(td * (2.0 / n), critic_inputs)
        self.critic_optimizer.step()
        self.critic.sync()

        # actor: -mean Q(o, g, pi(o, g)) + action_l2 * mean pi^2; the gradient flows through the
        # critic's activations to the action, never into the critic's weights
        pi, actor_inputs = self.actor.forward(x)
        q_pi, pi_inputs = self.critic.forward(torch.cat([x, pi], dim=-1))
        dq = torch.full_like(q_pi, -1.0 / n)
        d_pi = self.critic.backward(dq, pi_inputs, weights=False, input_columns=self.action_columns)
        d_pi += pi * (2.0 * self.action_l2 / pi.numel())
        self.actor.backward(d_pi, actor_inputs)
        self.actor_optimizer.step()
        self.actor.sync()

        actor_loss = -q_pi.mean() + self.action_l2 * pi.pow(2).mean()
        critic_loss, actor_loss, mean_q = torch.stack(
            [td.pow(2).mean(), actor_loss, q.mean()]).tolist()
        return UpdateStats(critic_loss, actor_loss, mean_q)

    @torch.no_grad()
    def update_targets(self) -> None:
        self.actor_target.soft_update(self.actor, self.polyak)
        self.critic_target.soft_update(self.critic, self.polyak)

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
