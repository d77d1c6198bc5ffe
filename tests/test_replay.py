"""ReplayMemory: a ring buffer of (obs, action, reward, next_obs, terminated)."""

from __future__ import annotations

import numpy as np
import pytest

from autorl_gym.replay import ReplayMemory

OBS_SHAPE, ACT_SHAPE = (3,), (2,)


def sample(replay: ReplayMemory, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A uniform batch, as every trainer draws one (indices, then one gather)."""
    return replay.gather(replay.sample_indices(n, rng))


def transitions(values) -> tuple[np.ndarray, ...]:
    """A batch whose every field encodes its value ``v`` so that slots can be identified."""
    v = np.asarray(values, dtype=np.float32)
    obs = np.repeat(v[:, None], 3, axis=1)
    action = np.repeat(v[:, None], 2, axis=1) + 0.5
    reward = v + 0.25
    next_obs = obs + 1000.0
    terminated = (v.astype(int) % 2).astype(np.float32)
    return obs, action, reward, next_obs, terminated


def add_values(replay: ReplayMemory, values) -> None:
    replay.add(*transitions(values))


def stored_values(replay: ReplayMemory) -> np.ndarray:
    """The value of each valid slot, read from obs, with every field checked for consistency."""
    v = replay.obs[: replay.size, 0]
    np.testing.assert_array_equal(replay.obs[: replay.size], np.repeat(v[:, None], 3, axis=1))
    np.testing.assert_array_equal(replay.actions[: replay.size], np.repeat(v[:, None], 2, axis=1) + 0.5)
    np.testing.assert_array_equal(replay.rewards[: replay.size], v + 0.25)
    np.testing.assert_array_equal(replay.next_obs[: replay.size], replay.obs[: replay.size] + 1000.0)
    np.testing.assert_array_equal(replay.terminated[: replay.size], v.astype(int) % 2)
    return v


def test_new_replay_is_empty():
    replay = ReplayMemory(5, OBS_SHAPE, ACT_SHAPE)
    assert len(replay) == 0 and replay.size == 0 and replay.pos == 0
    assert replay.capacity == 5
    assert replay.obs.shape == (5, 3) and replay.actions.shape == (5, 2)


@pytest.mark.parametrize("capacity", [0, -3])
def test_bad_capacity_raises(capacity):
    with pytest.raises(ValueError, match=f"capacity={capacity}"):
        ReplayMemory(capacity, OBS_SHAPE, ACT_SHAPE)


def test_single_transition_add():
    replay = ReplayMemory(5, OBS_SHAPE, ACT_SHAPE)
    replay.add(np.array([1.0, 2.0, 3.0]), np.array([0.1, -0.2]), 1.5, np.array([4.0, 5.0, 6.0]), True)
    assert len(replay) == 1 and replay.pos == 1
    np.testing.assert_array_equal(replay.obs[0], [1, 2, 3])
    np.testing.assert_array_equal(replay.actions[0], np.float32([0.1, -0.2]))
    assert replay.rewards[0] == 1.5
    np.testing.assert_array_equal(replay.next_obs[0], [4, 5, 6])
    assert replay.terminated[0] == 1.0
    # the rest is untouched
    assert not replay.obs[1:].any() and not replay.rewards[1:].any()


def test_batch_add_sets_size_and_pos():
    replay = ReplayMemory(5, OBS_SHAPE, ACT_SHAPE)
    add_values(replay, [10, 11, 12])
    assert len(replay) == 3 and replay.pos == 3
    np.testing.assert_array_equal(stored_values(replay), [10, 11, 12])
    add_values(replay, [13])
    assert len(replay) == 4 and replay.pos == 4


def test_wrap_around_overwrites_oldest():
    replay = ReplayMemory(5, OBS_SHAPE, ACT_SHAPE)
    add_values(replay, [0, 1, 2, 3])
    add_values(replay, [4, 5, 6])  # 5 and 6 wrap onto slots 0 and 1
    assert len(replay) == 5 and replay.pos == 2
    np.testing.assert_array_equal(stored_values(replay), [5, 6, 2, 3, 4])
    add_values(replay, [7])  # overwrites 2, the oldest survivor
    assert replay.pos == 3
    np.testing.assert_array_equal(stored_values(replay), [5, 6, 7, 3, 4])


def test_wrap_around_with_single_adds():
    replay = ReplayMemory(3, OBS_SHAPE, ACT_SHAPE)
    for v in range(7):
        obs, action, reward, next_obs, term = transitions([v])
        replay.add(obs[0], action[0], float(reward[0]), next_obs[0], float(term[0]))
    assert len(replay) == 3 and replay.pos == 7 % 3
    assert sorted(stored_values(replay).tolist()) == [4, 5, 6]


def test_batch_larger_than_capacity_keeps_newest():
    replay = ReplayMemory(4, OBS_SHAPE, ACT_SHAPE)
    add_values(replay, [100, 101])
    add_values(replay, list(range(10)))  # only 6, 7, 8, 9 survive
    assert len(replay) == 4
    values = stored_values(replay)
    assert sorted(values.tolist()) == [6, 7, 8, 9]
    # ring order is kept: the next write goes to the oldest survivor (6)
    assert values[replay.pos] == 6
    add_values(replay, [42])
    assert sorted(stored_values(replay).tolist()) == [7, 8, 9, 42]


def test_sampling_only_returns_filled_indices():
    replay = ReplayMemory(100, OBS_SHAPE, ACT_SHAPE)
    add_values(replay, [1, 2, 3])
    rng = np.random.default_rng(0)
    idx = replay.sample_indices(1000, rng)
    assert idx.shape == (1000,)
    assert idx.min() >= 0 and idx.max() < 3
    assert set(idx.tolist()) == {0, 1, 2}  # uniform over the valid part: all of it gets hit
    batch = sample(replay, 1000, rng)
    assert set(batch["obs"][:, 0].tolist()) <= {1.0, 2.0, 3.0}  # never an empty (zero) slot


def test_indices_of_any_shape_gather_whole_transitions():
    replay = ReplayMemory(100, OBS_SHAPE, ACT_SHAPE)
    add_values(replay, [1, 2, 3, 4])
    idx = replay.sample_indices((5, 7), np.random.default_rng(1))
    assert idx.shape == (5, 7)
    batch = replay.gather(idx)
    for name in ReplayMemory.FIELDS:
        field = getattr(replay, name)
        assert batch[name].shape == (5, 7, *field.shape[1:])
        np.testing.assert_array_equal(batch[name], field[idx])


def test_sample_batch_fields_match_and_are_float32():
    replay = ReplayMemory(10, OBS_SHAPE, ACT_SHAPE)
    add_values(replay, range(10))
    batch = sample(replay, 32, np.random.default_rng(1))
    assert set(batch) == {"obs", "actions", "rewards", "next_obs", "terminated"}
    assert batch["obs"].shape == (32, 3) and batch["actions"].shape == (32, 2)
    assert batch["rewards"].shape == (32,) and batch["terminated"].shape == (32,)
    for value in batch.values():
        assert value.dtype == np.float32
    v = batch["obs"][:, 0]
    np.testing.assert_array_equal(batch["rewards"], v + 0.25)
    np.testing.assert_array_equal(batch["next_obs"], batch["obs"] + 1000.0)
    np.testing.assert_array_equal(batch["terminated"], v.astype(int) % 2)


def test_same_seed_same_batch():
    replay = ReplayMemory(50, OBS_SHAPE, ACT_SHAPE)
    add_values(replay, range(50))
    a = sample(replay, 16, np.random.default_rng(123))
    b = sample(replay, 16, np.random.default_rng(123))
    c = sample(replay, 16, np.random.default_rng(124))
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["obs"], c["obs"])


def test_empty_sample_raises():
    replay = ReplayMemory(5, OBS_SHAPE, ACT_SHAPE)
    with pytest.raises(ValueError, match="empty"):
        sample(replay, 4, np.random.default_rng(0))
