"""DDPG's update against a plain autograd implementation of the same losses (float64)."""

import io

import numpy as np
import pytest
import torch
from test_networks import autograd_twin
from torch import nn

from pggbench.ddpg import DDPG
from pggbench.replay import Batch

OBS, GOAL, ACT, N = 7, 3, 2, 64
GAMMA, POLYAK, L2, LR = 0.98, 0.95, 1.0, 0.05


def random_batch(rng: np.random.Generator) -> Batch:
    return Batch(
        rng.normal(size=(N, OBS)).astype(np.float32),
        rng.uniform(-2, 2, (N, ACT)).astype(np.float32),
        -rng.integers(0, 2, N).astype(np.float32),
        rng.normal(size=(N, OBS)).astype(np.float32),
        rng.normal(size=(N, GOAL)),
        np.zeros(N, bool),
    )


def flat(net: nn.Sequential) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in net.parameters()])


@pytest.mark.slow
def test_update_follows_the_ddpg_losses():
    torch.manual_seed(0)
    agent = DDPG(
        OBS,
        GOAL,
        ACT,
        action_max=2.0,
        hidden=[16, 16],
        lr_actor=LR,
        lr_critic=LR,
        gamma=GAMMA,
        polyak=POLYAK,
        action_l2=L2,
        clip_obs=200.0,
        norm_eps=0.01,
        norm_clip=5.0,
    )
    # plain SGD on both sides, so the comparison checks the losses' gradients, not Adam's
    agent.actor_optimizer = torch.optim.SGD([agent.actor.params], lr=LR)
    agent.critic_optimizer = torch.optim.SGD([agent.critic.params], lr=LR)
    actor, critic = autograd_twin(agent.actor), autograd_twin(agent.critic)
    actor_target, critic_target = (
        autograd_twin(agent.actor_target),
        autograd_twin(agent.critic_target),
    )
    clip_return = 1.0 / (1.0 - GAMMA)
    rng = np.random.default_rng(0)

    for _ in range(3):
        batch = random_batch(rng)
        stats = agent.update(batch)

        x = agent._inputs(batch.observations, batch.goals).double()
        x_next = agent._inputs(batch.next_observations, batch.goals).double()
        a = torch.from_numpy(batch.actions / 2.0).double()
        r = torch.from_numpy(batch.rewards).double().unsqueeze(-1)
        with torch.no_grad():
            q_next = critic_target(torch.cat([x_next, actor_target(x_next)], -1))
            y = (r + GAMMA * q_next).clamp(-clip_return, 0.0)
        q = critic(torch.cat([x, a], -1))
        critic_loss = (q - y).pow(2).mean()
        critic.zero_grad()
        critic_loss.backward()
        with torch.no_grad():
            for p in critic.parameters():
                p -= LR * p.grad
        pi = actor(x)
        actor_loss = -critic(torch.cat([x, pi], -1)).mean() + L2 * pi.pow(2).mean()
        actor.zero_grad()
        grads = torch.autograd.grad(actor_loss, list(actor.parameters()))
        with torch.no_grad():
            for p, g in zip(actor.parameters(), grads):
                p -= LR * g

        assert np.isclose(stats.critic_loss, critic_loss.item(), rtol=1e-4)
        assert np.isclose(stats.actor_loss, actor_loss.item(), rtol=1e-4)
        assert np.isclose(stats.mean_q, q.mean().item(), rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(agent.critic.params.double(), flat(critic), rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(agent.actor.params.double(), flat(actor), rtol=1e-4, atol=1e-5)

    agent.update_targets()
    expected = POLYAK * flat(critic_target) + (1 - POLYAK) * flat(critic)
    torch.testing.assert_close(agent.critic_target.params.double(), expected, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(
        agent.actor_target.params.double(),
        POLYAK * flat(actor_target) + (1 - POLYAK) * flat(actor),
        rtol=1e-4,
        atol=1e-5,
    )


def test_state_dict_round_trip_continues_identically():
    def make():
        return DDPG(OBS, GOAL, ACT, 1.0, [16, 16], 1e-3, 1e-3, GAMMA, POLYAK, L2, 200.0, 0.01, 5.0)

    torch.manual_seed(0)
    agent, copy = make(), make()
    rng = np.random.default_rng(1)
    for _ in range(3):
        agent.update(random_batch(rng))
    saved = io.BytesIO()  # through torch.save, as a checkpoint goes
    torch.save(agent.state_dict(), saved)
    saved.seek(0)
    copy.load_state_dict(torch.load(saved, weights_only=False))
    batch = random_batch(rng)
    agent.update(batch)
    copy.update(batch)
    for name in ("actor", "critic", "actor_target", "critic_target"):
        assert torch.equal(getattr(agent, name).params, getattr(copy, name).params)


def test_policy_acts_as_the_formula_step_after_step():
    """An episode's policy (goals normalised once, one reused input buffer) gives, call after
    call, the actions of the normalised inputs computed from scratch in float64."""
    torch.manual_seed(0)
    agent = DDPG(OBS, GOAL, ACT, 2.0, [16, 16], 1e-3, 1e-3, GAMMA, POLYAK, L2, 3.0, 0.01, 5.0)
    rng = np.random.default_rng(2)
    agent.obs_normalizer.update(rng.normal(1.0, 2.0, (50, OBS)))
    agent.goal_normalizer.update(rng.normal(-1.0, 0.5, (50, GOAL)))
    goals = rng.normal(size=(4, GOAL))
    actor = autograd_twin(agent.actor)

    def normalised(x, normalizer):
        mean, std = normalizer.mean.astype(np.float64), normalizer.std.astype(np.float64)
        return np.clip((x - mean) / std, -5.0, 5.0)

    act = agent.policy(goals)
    for _ in range(3):
        observations = rng.normal(0.0, 4.0, (4, OBS)).astype(np.float32)  # some beyond clip_obs
        inputs = np.concatenate(
            [
                normalised(np.clip(observations, -3.0, 3.0), agent.obs_normalizer),
                normalised(goals, agent.goal_normalizer),
            ],
            axis=-1,
        )
        with torch.no_grad():
            expected = actor(torch.from_numpy(inputs)).numpy() * 2.0
        np.testing.assert_allclose(act(observations), expected, rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(agent.act(observations, goals), act(observations))


def test_goal_sign_target_gives_q_and_minus_q_one_input_and_the_default_keeps_them_apart():
    """With a goal reference (config goal_sign = "target") a quaternion goal and its negative
    (one orientation) get the same actions, values and update, to the bit; without, they are
    two inputs. The reference's own side is left as it is."""
    reference = np.array([0.0, 0.0, 0.0, 1.0])
    rng = np.random.default_rng(3)
    obs = rng.normal(size=(5, OBS)).astype(np.float32)
    goals = rng.normal(size=(5, 4))
    goals /= np.linalg.norm(goals, axis=1, keepdims=True)

    def agent(reference):
        torch.manual_seed(0)
        return DDPG(
            OBS,
            4,
            ACT,
            1.0,
            [16, 16],
            LR,
            LR,
            GAMMA,
            POLYAK,
            L2,
            200.0,
            0.01,
            5.0,
            goal_reference=reference,
        )

    signed, plain = agent(reference), agent(None)
    for learner in (signed, plain):
        learner.goal_normalizer.update(learner.goal_view(goals))
    assert np.array_equal(signed.act(obs, goals), signed.act(obs, -goals))
    assert np.array_equal(signed.value(obs, goals), signed.value(obs, -goals))
    assert not np.array_equal(plain.act(obs, goals), plain.act(obs, -goals))
    on_its_side = np.where(goals @ reference < 0, -1.0, 1.0)[:, None] * goals
    assert np.array_equal(signed.goal_view(goals), on_its_side)
    assert np.array_equal(plain.goal_view(goals), goals)
    # an update on a batch and on the batch with its goals negated: the same networks after
    batch = random_batch(rng)
    quats = rng.normal(size=(N, 4))
    batch = Batch(
        batch.observations,
        batch.actions,
        batch.rewards,
        batch.next_observations,
        quats / np.linalg.norm(quats, axis=1, keepdims=True),
        batch.relabelled,
    )
    twins = agent(reference), agent(reference)
    for learner, sign in zip(twins, (1.0, -1.0)):
        learner.goal_normalizer.update(learner.goal_view(sign * batch.goals))
        learner.update(
            Batch(
                batch.observations,
                batch.actions,
                batch.rewards,
                batch.next_observations,
                sign * batch.goals,
                batch.relabelled,
            )
        )
    assert torch.equal(twins[0].actor.params, twins[1].actor.params)
    assert torch.equal(twins[0].critic.params, twins[1].critic.params)
