"""FrameReplay: pixel transitions with every frame stored once, exactly equal to whole stacks."""

from __future__ import annotations

import numpy as np
import pytest

from autorl_gym.algorithms.dqn import n_step_transitions
from autorl_gym.replay import FrameReplay, ReplayMemory, replay_from_spec, transition_bytes

STACK, H, W = 4, 6, 5
SHAPE = (STACK, H, W)


def rollout(rng: np.random.Generator, lengths, noise_frames: bool = False) -> dict[str, np.ndarray]:
    """Episodes of frame stacks as ``FrameStackObservation`` makes them: the reset screen repeated, then one new
    screen per step; ``next_obs[t]`` is ``obs[t + 1]`` inside an episode. ``noise_frames``: stacks that share
    nothing (every frame of every stack random)."""
    keys = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")
    out = {k: [] for k in keys}
    for i, length in enumerate(lengths):
        screens = rng.integers(0, 256, size=(length + 1, H, W), dtype=np.uint8)
        padded = np.concatenate([np.repeat(screens[:1], STACK - 1, axis=0), screens])
        stacks = np.stack([padded[t : t + STACK] for t in range(length + 1)])
        if noise_frames:
            stacks = rng.integers(0, 256, size=stacks.shape, dtype=np.uint8)
        out["obs"].append(stacks[:-1])
        out["next_obs"].append(stacks[1:])
        out["actions"].append(rng.integers(0, 3, size=length))
        out["rewards"].append(rng.normal(size=length).astype(np.float32))
        end = np.zeros(length, np.float32)
        terminated, truncated = end.copy(), end.copy()
        (terminated if i % 2 == 0 else truncated)[-1] = 1.0
        out["terminated"].append(terminated)
        out["truncated"].append(truncated)
    return {k: np.concatenate(v) for k, v in out.items()}


def add(replays, batch, n=3):
    t = n_step_transitions(batch, n, 0.9)
    for replay in replays:
        replay.add(t["obs"], t["actions"], t["rewards"], t["next_obs"], t["terminated"], t["discounts"])


def assert_same(a: ReplayMemory, b: ReplayMemory) -> None:
    """The two replays hold the same transitions in the same slots and sample the same batches."""
    assert (len(a), a.pos) == (len(b), b.pos)
    everything = np.arange(len(a))
    got, want = a.gather(everything), b.gather(everything)
    assert set(got) == set(want)
    for key in want:
        assert got[key].dtype == want[key].dtype, key
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    np.testing.assert_array_equal(a.observations(everything), b.observations(everything))
    idx_a = a.sample_indices((3, 8), np.random.default_rng(7))
    idx_b = b.sample_indices((3, 8), np.random.default_rng(7))
    np.testing.assert_array_equal(idx_a, idx_b)


@pytest.mark.parametrize("noise_frames", [False, True])
def test_gather_equals_whole_stacks_through_wrap_around_and_growth(noise_frames):
    rng = np.random.default_rng(0)
    whole = ReplayMemory(40, SHAPE, (), discrete=True, obs_dtype=np.uint8)
    frames = FrameReplay(40, SHAPE, frame_capacity=2 * STACK)  # far too small: the ring must grow
    for _ in range(12):  # 12 rollouts of 1-3 episodes: the ring of 40 transitions laps several times
        add([whole, frames], rollout(rng, rng.integers(1, 12, size=rng.integers(1, 4)), noise_frames))
        assert_same(frames, whole)
    live = frames.frame_count - frames.live_frame
    assert live <= frames.frame_capacity
    if not noise_frames:  # one new screen per step, plus one per episode start (the repeated reset screen)
        assert frames.frame_capacity < 3 * 40


def test_a_frame_stack_stores_about_one_frame_per_transition():
    rng = np.random.default_rng(1)
    replay = FrameReplay(10_000, SHAPE)
    lengths = [200, 150, 300]
    add([replay], rollout(rng, lengths))
    # each episode: its reset screen, then one screen per step (the next_obs of its last step included)
    assert replay.frame_count == sum(length + 1 for length in lengths)
    stored = replay.frame_count * H * W
    whole = len(replay) * 2 * STACK * H * W
    assert whole / stored > 7.5
    assert transition_bytes((4, 84, 84), 1, pixels=True) < transition_bytes((4, 84, 84), 1) / 4 / 7


def test_state_round_trip_continues_exactly():
    rng = np.random.default_rng(2)
    replay = FrameReplay(30, SHAPE, frame_capacity=16)
    for _ in range(5):
        add([replay], rollout(rng, [9, 4]))
    state = replay.state()
    assert len(state["frames"]) == replay.frame_count - replay.live_frame  # only the live frames are kept
    loaded = FrameReplay(30, SHAPE)
    loaded.load_state(state)
    assert_same(loaded, replay)
    more = rollout(rng, [13, 2, 7])
    add([replay, loaded], more)
    assert_same(loaded, replay)
    assert (loaded.frame_capacity, loaded.frame_count) == (replay.frame_capacity, replay.frame_count)


def test_copy_is_independent():
    rng = np.random.default_rng(3)
    replay = FrameReplay(50, SHAPE)
    add([replay], rollout(rng, [10]))
    twin = replay.copy()
    assert isinstance(twin, FrameReplay)
    assert_same(twin, replay)
    add([twin], rollout(rng, [5]))
    assert len(replay) == 10 and len(twin) == 15


@pytest.mark.parametrize("pixels", [False, True])
def test_a_mirror_kept_by_changes_equals_the_replay(pixels):
    rng = np.random.default_rng(4)
    if pixels:
        replay: ReplayMemory = FrameReplay(40, SHAPE, frame_capacity=12)
    else:
        replay = ReplayMemory(40, SHAPE, (), discrete=True, obs_dtype=np.uint8)
    add([replay], rollout(rng, [6]))
    mirror = replay_from_spec(replay.spec())
    mirror.load_state(replay.state())
    cursor = replay.cursor()
    for lengths in ([3], [5, 8], [1], [12, 3, 2]):  # several adds between syncs; the frame ring grows
        for length in lengths:
            add([replay], rollout(rng, [length]))
        changes = replay.changes_since(cursor)
        assert changes is not None
        mirror.apply_changes(changes)
        cursor = replay.cursor()
        assert_same(mirror, replay)
    add([replay], rollout(rng, [45]))  # more rows than the ring holds since the cursor: only a full copy
    assert replay.changes_since(cursor) is None
    cursor = replay.cursor()
    replay.load_state(replay.state())  # a load since the cursor: stale
    assert replay.changes_since(cursor) is None


def test_a_state_of_whole_stacks_is_refused_clearly():
    rng = np.random.default_rng(5)
    whole = ReplayMemory(20, SHAPE, (), discrete=True, obs_dtype=np.uint8)
    add([whole], rollout(rng, [5]))
    with pytest.raises(ValueError, match="whole observation stacks"):
        FrameReplay(20, SHAPE).load_state(whole.state())


def test_bad_shapes_get_one_clear_error():
    with pytest.raises(ValueError, match=r"invalid obs_shape=\(8,\)"):
        FrameReplay(10, (8,))
    with pytest.raises(ValueError, match="invalid frame_capacity=3"):
        FrameReplay(10, SHAPE, frame_capacity=3)
    replay = FrameReplay(10, SHAPE)
    with pytest.raises(ValueError, match=r"observations of shape \(3, 6, 5\)"):
        bad = np.zeros((2, 3, H, W), np.uint8)
        replay.add(bad, np.zeros(2, np.int64), np.zeros(2), bad, np.zeros(2), np.ones(2))


def test_a_state_with_a_frame_capacity_it_cannot_have_is_one_error():
    """Regression: an Atari checkpoint's frame capacity of 10^9 gave a raw MemoryError (and no fallback to an
    older checkpoint). The capacity must hold the live frames and stay within what the ring can grow to."""
    rng = np.random.default_rng(2)
    replay = FrameReplay(30, SHAPE, frame_capacity=16)
    add([replay], rollout(rng, [9, 4]))
    state = replay.state()
    for bad in (10**9, len(state["frames"]) - 1):
        with pytest.raises(ValueError, match=f"replay frame_capacity={bad:,}: must hold its"):
            FrameReplay(30, SHAPE).load_state({**state, "frame_capacity": bad})
