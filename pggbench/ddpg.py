"""The learner stage: goal-conditioned DDPG as in baselines' HER.

Actor and critic see (normalised observation, normalised goal). The critic regresses on
r + gamma * Q'(o', g, pi'(o', g)), clipped to [-1/(1-gamma), 0], the range of returns of a
-1/0 sparse reward; the actor maximises Q with an L2 penalty on its (scaled) actions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from pggbench.networks import MLP
from pggbench.normalizer import Normalizer
from pggbench.quaternion import in_hemisphere_of
from pggbench.replay import Batch

PRECISIONS = ("fp32", "bf16")  # the learner's compute dtype; weights and Adam stay fp32
NETWORKS = ("actor", "critic", "actor_target", "critic_target")
OPTIMIZERS = ("actor_optimizer", "critic_optimizer")


@dataclass
class UpdateStats:
    critic_loss: float
    actor_loss: float
    mean_q: float


class DDPG:
    def __init__(
        self,
        obs_dim: int,
        goal_dim: int,
        action_dim: int,
        action_max: float,
        hidden: list[int],
        lr_actor: float,
        lr_critic: float,
        gamma: float,
        polyak: float,
        action_l2: float,
        clip_obs: float,
        norm_eps: float,
        norm_clip: float,
        device: str = "cpu",
        precision: str = "fp32",
        goal_reference: np.ndarray | None = None,
    ):
        self.device = torch.device(device)
        # orientation goals given on this quaternion's side (config goal_sign = "target")
        self.goal_reference = goal_reference
        if precision not in PRECISIONS:
            raise ValueError(f"unknown precision '{precision}'; valid: {', '.join(PRECISIONS)}")
        self.action_max, self.gamma, self.polyak, self.action_l2 = (
            action_max,
            gamma,
            polyak,
            action_l2,
        )
        self.clip_obs, self.precision = clip_obs, precision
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

    def goal_view(self, goals: np.ndarray) -> np.ndarray:
        """Goals as the networks and the goal normaliser see them: as given, or with
        `goal_reference`, each quaternion on its side (q and -q are one orientation)."""
        if self.goal_reference is None:
            return goals
        return in_hemisphere_of(goals, self.goal_reference)

    def _inputs(self, observations: np.ndarray, goals: np.ndarray) -> torch.Tensor:
        o = self.obs_normalizer.normalize(np.clip(observations, -self.clip_obs, self.clip_obs))
        g = self.goal_normalizer.normalize(self.goal_view(goals))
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
        goals = self.goal_normalizer.normalize(self.goal_view(goals))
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
        return UpdateStats(*_update(self, x, x_next, actions, rewards))

    @torch.no_grad()
    def update_targets(self: DDPG | SeedBatch) -> None:
        self.actor_target.soft_update(self.actor, self.polyak)
        self.critic_target.soft_update(self.critic, self.polyak)

    def state_dict(self) -> dict:
        state = {name: getattr(self, name).state_dict() for name in NETWORKS + OPTIMIZERS}
        state["obs_normalizer"] = self.obs_normalizer.state_dict()
        state["goal_normalizer"] = self.goal_normalizer.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        for name, value in state.items():
            getattr(self, name).load_state_dict(value)


def _update(
    learner: DDPG | SeedBatch,
    x: torch.Tensor,
    x_next: torch.Tensor,
    actions: torch.Tensor,
    rewards: torch.Tensor,
) -> list:
    """The update's arithmetic, for one learner (x is (batch, inputs)) or a SeedBatch (x is
    (seeds, batch, inputs)): one critic step, then one actor step against the updated critic.
    Returns [critic loss, actor loss, mean Q], floats, or lists of one per seed."""
    n = x.shape[-2]
    next_actions, _ = learner.actor_target.forward(x_next)
    q_next, _ = learner.critic_target.forward(torch.cat([x_next, next_actions], dim=-1))
    y = (rewards + learner.gamma * q_next).clamp_(-learner.clip_return, 0.0)

    # critic: mean (Q(o, g, a) - y)^2
    q, critic_inputs = learner.critic.forward(torch.cat([x, actions], dim=-1))
    td = q - y
    learner.critic.backward(td * (2.0 / n), critic_inputs)
    learner.critic_optimizer.step()
    learner.critic.sync()

    # actor: -mean Q(o, g, pi(o, g)) + action_l2 * mean pi^2; the gradient flows through the
    # critic's activations to the action, never into the critic's weights
    pi, actor_inputs = learner.actor.forward(x)
    q_pi, pi_inputs = learner.critic.forward(torch.cat([x, pi], dim=-1))
    dq = torch.full_like(q_pi, -1.0 / n)
    d_pi = learner.critic.backward(
        dq, pi_inputs, weights=False, input_columns=learner.action_columns
    )
    assert d_pi is not None  # returned whenever input_columns is given
    d_pi += pi * (2.0 * learner.action_l2 / (n * pi.shape[-1]))
    learner.actor.backward(d_pi, actor_inputs)
    learner.actor_optimizer.step()
    learner.actor.sync()

    per_seed = (-2, -1)  # the mean over one seed's batch
    actor_loss = -q_pi.mean(per_seed) + learner.action_l2 * pi.pow(2).mean(per_seed)
    return torch.stack([td.pow(2).mean(per_seed), actor_loss, q.mean(per_seed)]).tolist()


class SeedBatch:
    """N seeds' DDPG learners of one config, updated together (issue 18's seed batching).

    Each of the four networks is stacked over the seeds (MLP's `seeds`), so each layer of an
    update is one batched matmul, and each optimiser is one fused Adam step over all seeds'
    parameters. The seeds' own DDPGs keep their normalisers, act, evaluate and checkpoint as
    before: update_targets() (the end of a cycle, before the next collection) writes the stacks'
    weights and Adam moments back into them, so a seed's checkpoint is an unbatched cell's and
    either kind resumes the other. All seeds must be at the same update count (one Adam step
    count).

    A seed's numbers are its unbatched DDPG's, bit for bit, whichever seeds share its batch and
    wherever it sits in it, on the CPU (tests/test_seed_batch.py; the two kernel facts this
    rests on are in networks._linear and below). On CUDA, where cuBLAS may pick other kernels
    for batched matmuls, that is not checked.
    """

    # set by name in __init__ (NETWORKS, OPTIMIZERS): DDPG's four networks stacked, two optimisers
    actor: MLP
    actor_target: MLP
    critic: MLP
    critic_target: MLP
    actor_optimizer: torch.optim.Adam
    critic_optimizer: torch.optim.Adam

    def __init__(self, agents: list[DDPG]):
        first = agents[0]
        self.agents = agents
        self.device, self.action_max = first.device, first.action_max
        self.gamma, self.clip_return, self.polyak = first.gamma, first.clip_return, first.polyak
        self.action_l2, self.action_columns = first.action_l2, first.action_columns
        steps = {_adam_step(agent.actor_optimizer) for agent in agents}
        if len(steps) > 1:
            raise ValueError(f"a seed batch needs its seeds at one update count, not {steps}")
        for name in NETWORKS:
            net = getattr(first, name)
            setattr(
                self,
                name,
                MLP(net.sizes, net.tanh_out, self.device, first.precision, seeds=len(agents)),
            )
        # one fused step over every seed's every layer, each (seed, layer) piece its own
        # tensor: over the stack as one tensor, a seed's rounding depended on where it sat in
        # the stack; piece by piece it is the unbatched Adam's
        for name, net in zip(OPTIMIZERS, ("actor", "critic")):
            stack = getattr(self, net)
            group = {k: v for k, v in getattr(first, name).param_groups[0].items() if k != "params"}
            pieces = []
            for seed in range(len(agents)):
                for piece, grad in zip(
                    stack.pieces(stack.params, seed), stack.pieces(stack.grad, seed)
                ):
                    piece.grad = grad
                    pieces.append(piece)
            setattr(self, name, _PieceAdam(pieces, **group))
        self._copy(into_stack=True)

    def _copy(self, into_stack: bool) -> None:
        """Every seed's networks and Adam moments into the stacks, or back out of them."""
        for name in NETWORKS:
            stack = getattr(self, name)
            for seed, agent in enumerate(self.agents):
                own = getattr(agent, name)
                if into_stack:
                    stack.set_row(stack.params, seed, own.params)
                else:
                    own.params.copy_(stack.row(stack.params, seed))
                    own.sync()
            if into_stack:
                stack.sync()
        for name in OPTIMIZERS:
            stacked = getattr(self, name)
            pieces = stacked.param_groups[0]["params"]
            per_seed = len(pieces) // len(self.agents)
            for seed, agent in enumerate(self.agents):
                optimizer = getattr(agent, name)
                own = optimizer.state[optimizer.param_groups[0]["params"][0]]
                mine = pieces[seed * per_seed : (seed + 1) * per_seed]
                if into_stack and own:
                    offset = 0
                    for piece in mine:
                        size = piece.numel()
                        stacked.state[piece] = {
                            "step": own["step"].clone(),
                            **{
                                key: own[key][offset : offset + size].view_as(piece).clone()
                                for key in ("exp_avg", "exp_avg_sq")
                            },
                        }
                        offset += size
                    stacked.lists = None  # new moment tensors: _PieceAdam gathers them again
                elif not into_stack and stacked.state[mine[0]]:
                    own.update(
                        step=stacked.state[mine[0]]["step"].clone(),
                        **{
                            key: torch.cat([stacked.state[p][key].flatten() for p in mine])
                            for key in ("exp_avg", "exp_avg_sq")
                        },
                    )

    def _stack(self, tensors: list[np.ndarray]) -> torch.Tensor:
        return torch.from_numpy(np.stack(tensors)).to(self.device)

    @torch.no_grad()
    def update(self, batches: list[Batch]) -> list[UpdateStats]:
        """One update of every seed, seed s on batches[s] (drawn from its own replay)."""
        agents = self.agents
        x = torch.stack([a._inputs(b.observations, b.goals) for a, b in zip(agents, batches)])
        x_next = torch.stack(
            [a._inputs(b.next_observations, b.goals) for a, b in zip(agents, batches)]
        )
        actions = self._stack([b.actions / self.action_max for b in batches])
        rewards = self._stack([b.rewards for b in batches]).unsqueeze(-1)
        return [UpdateStats(*row) for row in zip(*_update(self, x, x_next, actions, rewards))]

    @torch.no_grad()
    def update_targets(self) -> None:
        """The target networks' step, then every seed's state back into its own DDPG."""
        DDPG.update_targets(self)
        self._copy(into_stack=False)


class _PieceAdam(torch.optim.Adam):
    """A seed batch's Adam: torch's fused Adam kernel over every (seed, layer) piece, called on
    lists of the pieces, their gradients and moments gathered once, not at every step:
    Optimizer.step gathers them anew each time, a Python loop over 5 seeds x 8 pieces that was
    a third of the step's time. The pieces also share one step count, a tensor stepped once:
    torch steps each piece's own (a _foreach_add_ over 40 one-element tensors that took half
    as long as the kernel itself). The kernel reads the same count and writes the same
    tensors, so the bits are the unbatched Adam's (tests/test_seed_batch.py)."""

    def __init__(self, pieces: list[torch.Tensor], **group):
        super().__init__(pieces, **group)
        if (
            group.get("amsgrad")
            or not group.get("fused")
            or group.get("maximize")
            or group.get("decoupled_weight_decay")
        ):
            raise ValueError(
                "a seed batch steps a fused Adam, without amsgrad, maximize or "
                "decoupled weight decay"
            )
        self.lists: tuple | None = None

    def step(self, closure=None):
        if closure is not None or not self.state:  # the first step makes the moments
            return super().step(closure)
        group = self.param_groups[0]
        if self.lists is None:
            params = group["params"]
            states = [self.state[p] for p in params]
            counts = {int(state["step"]) for state in states}
            if len(counts) > 1:
                raise ValueError(f"the pieces of a seed batch's Adam are at steps {counts}")
            count = states[0]["step"].clone()
            for state in states:
                state["step"] = count  # one tensor, stepped once for all
            self.lists = (
                params,
                [p.grad for p in params],
                *([state[key] for state in states] for key in ("exp_avg", "exp_avg_sq")),
                count,
                [count] * len(params),
            )
        params, grads, exp_avgs, exp_avg_sqs, count, counts = self.lists
        count.add_(1)
        beta1, beta2 = group["betas"]
        torch._fused_adam_(
            params,
            grads,
            exp_avgs,
            exp_avg_sqs,
            [],
            counts,
            lr=group["lr"],
            beta1=beta1,
            beta2=beta2,
            weight_decay=group["weight_decay"],
            eps=group["eps"],
            amsgrad=False,
            maximize=False,
            grad_scale=None,
            found_inf=None,
        )


def _adam_step(optimizer: torch.optim.Optimizer) -> int:
    state = optimizer.state.get(optimizer.param_groups[0]["params"][0], {})
    return int(state["step"]) if state else 0
