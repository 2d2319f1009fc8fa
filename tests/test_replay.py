import numpy as np
import pytest

from pggbench.replay import Episode, ReplayBuffer
from pggbench.task import load_task

T = 50  # fetch-reach-far's episode length


def make_episode(index: int, rng) -> Episode:
    # achieved goal at step t encodes (episode, t) so a relabelled goal reveals where it came from
    steps = np.arange(T + 1, dtype=float)
    achieved = np.stack([np.full(T + 1, index), steps, rng.normal(size=T + 1) * 0.01], axis=1)
    observations = np.concatenate([achieved, np.zeros((T + 1, 7))], axis=1).astype(np.float32)
    return Episode(
        observations,
        achieved,
        rng.normal(size=(T, 4)).astype(np.float32),
        np.array([index, 1000.0, 0.0]),
        np.ones(T + 1, bool),
    )


@pytest.fixture
def filled():
    task = load_task("fetch-reach-far")
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(task, 10, 3, 4, size=20 * T, target=np.array([0.0, 0.0, 0.0]))
    for i in range(20):
        buffer.add(make_episode(i, rng))
    return task, buffer


def test_her_future_goals_come_from_the_same_episode_later(filled):
    task, buffer = filled
    batch = buffer.sample(20_000, np.random.default_rng(1), future_p=0.8)
    episode_of_obs = batch.observations[:, 0]
    step_of_obs = batch.observations[:, 1]
    relabelled = batch.relabelled
    assert 0.78 < relabelled.mean() < 0.82
    # relabelled goal: same episode, a step in [t+1, T]
    np.testing.assert_array_equal(batch.goals[relabelled, 0], episode_of_obs[relabelled])
    future_step = batch.goals[relabelled, 1]
    assert np.all(future_step >= step_of_obs[relabelled] + 1) and np.all(future_step <= T)
    # the rest keep the episode's own desired goal
    np.testing.assert_array_equal(batch.goals[~relabelled, 1], 1000.0)
    # next observation is the step after
    np.testing.assert_array_equal(batch.next_observations[:, 1], step_of_obs + 1)


def test_rewards_are_the_sparse_reward_of_next_achieved_goal(filled):
    task, buffer = filled
    batch = buffer.sample(5000, np.random.default_rng(2), future_p=0.8)
    next_achieved = batch.next_observations[:, :3].astype(float)
    distance = np.linalg.norm(next_achieved - batch.goals, axis=1)  # computed here, not by pggbench
    expected = np.where(distance < 0.05, 0.0, -1.0)
    np.testing.assert_array_equal(batch.rewards, expected)
    # goals relabelled with the very next step are reached: those rewards must be 0
    immediate = batch.relabelled & (batch.goals[:, 1] == batch.observations[:, 1] + 1)
    assert immediate.any() and np.all(batch.rewards[immediate] == 0.0)


def test_without_her_no_goal_changes(filled):
    _, buffer = filled
    batch = buffer.sample(1000, np.random.default_rng(3), future_p=0.0)
    assert not batch.relabelled.any()
    np.testing.assert_array_equal(batch.goals[:, 1], 1000.0)
    np.testing.assert_array_equal(batch.rewards, -1.0)


def test_ring_buffer_keeps_the_newest_episodes():
    task = load_task("fetch-reach-far")
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(task, 10, 3, 4, size=3 * T, target=np.zeros(3))
    slots = [buffer.add(make_episode(i, rng)) for i in range(5)]
    assert slots == [0, 1, 2, 0, 1] and buffer.n_episodes == 3
    assert sorted(buffer.achieved_goals[:, 0, 0]) == [2.0, 3.0, 4.0]


def test_chunks_restore_the_ring_exactly():
    """A buffer rebuilt from per-epoch chunks equals the one that stored the episodes, also after
    the ring wrapped, and chunks whose episodes all left the ring are not needed."""
    task = load_task("fetch-reach-far")
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(task, 10, 3, 4, size=5 * T, target=np.zeros(3))
    chunks, saved = [], 0
    for epoch_episodes in (3, 2, 4):  # 9 stored, ring of 5: episodes 4..8 remain
        for _ in range(epoch_episodes):
            buffer.add(make_episode(buffer.n_stored, rng))
        chunks.append(buffer.chunk(saved))
        saved = buffer.n_stored
    assert [int(c["start"]) for c in chunks] == [0, 3, 5]
    rebuilt = ReplayBuffer(task, 10, 3, 4, size=5 * T, target=np.zeros(3))
    rebuilt.restore(chunks[1:], n_stored=9)  # chunk 0 holds episodes 0-2 only: all gone
    for name in ReplayBuffer.ARRAYS:
        assert np.array_equal(getattr(rebuilt, name), getattr(buffer, name)), name
    assert (rebuilt.n_stored, rebuilt.n_episodes, rebuilt._next) == (9, 5, 4)
    assert sorted(rebuilt.achieved_goals[:, 0, 0]) == [4.0, 5.0, 6.0, 7.0, 8.0]
    assert rebuilt.add(make_episode(9, rng)) == buffer.add(make_episode(9, rng))


def test_restore_refuses_missing_episodes():
    task = load_task("fetch-reach-far")
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(task, 10, 3, 4, size=5 * T, target=np.zeros(3))
    for i in range(4):
        buffer.add(make_episode(i, rng))
    late = buffer.chunk(2)
    with pytest.raises(ValueError, match="up to 0, not 4"):
        ReplayBuffer(task, 10, 3, 4, size=5 * T, target=np.zeros(3)).restore([late], 4)
    with pytest.raises(ValueError, match="not all in the buffer"):
        buffer.chunk(-1)


def test_random_replacement_fills_in_order_then_replaces_uniformly_drawn_slots():
    """The authors' _get_storage_idx: slots in order until full, then a slot drawn uniformly
    for each new episode; chunks with each episode's number restore the buffer exactly."""
    task = load_task("fetch-reach-far")
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(task, 10, 3, 4, size=4 * T, target=np.zeros(3), replacement="random")
    assert [buffer.add(make_episode(i, rng)) for i in range(4)] == [0, 1, 2, 3]
    draws = np.random.default_rng(9)
    expected = np.random.default_rng(9).integers(4, size=2000)
    slots = [buffer.add(make_episode(4 + i, rng), draws) for i in range(2000)]
    assert slots == expected.tolist()
    assert sorted(buffer.achieved_goals[:, 0, 0]) == sorted(buffer.stored_index.tolist())
    counts = np.bincount(slots, minlength=4)
    assert counts.min() > 420  # 500 each expected; a ring would be exactly 500, random is not
    assert len(set(counts.tolist())) > 1
    # each episode's number, and restore from the chunks of the episodes still held
    chunks = [buffer.chunk(0)]
    rebuilt = ReplayBuffer(task, 10, 3, 4, size=4 * T, target=np.zeros(3), replacement="random")
    rebuilt.restore(chunks, buffer.n_stored, buffer.stored_index)
    for name in ReplayBuffer.ARRAYS:
        assert np.array_equal(getattr(rebuilt, name), getattr(buffer, name)), name
    assert buffer.oldest() == int(buffer.stored_index.min())
    with pytest.raises(ValueError, match="needs the cell's rng"):
        buffer.add(make_episode(0, rng))
