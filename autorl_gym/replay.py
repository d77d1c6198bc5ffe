"""The replay memory that the whole population shares (or, with ``shared_replay=False``, one per member)."""

from __future__ import annotations

import os

import numpy as np


class SharedReplay:
    """Preallocated ring buffer of transitions ``(obs, action, reward, next_obs, terminated)``.

    ``terminated`` is the true end of an episode; a time-limit truncation is
    stored as ``terminated=False`` so TD3 still bootstraps from ``next_obs``.
    Once full, the oldest transitions are overwritten.

    For DQN (``discrete=True``) the actions are ``int64`` indices and every
    transition is an n-step one: ``rewards`` holds its discounted n-step return
    and an extra field ``discounts`` its bootstrap factor ``gamma^m``.

    :param capacity: number of transitions kept.
    :param obs_shape: shape of one observation.
    :param action_shape: shape of one action (``()`` for a discrete one).
    :param discrete: integer actions and a ``discounts`` field (DQN).
    """

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...],
        action_shape: tuple[int, ...],
        discrete: bool = False,
        obs_dtype: type = np.float32,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"invalid capacity={capacity}: must be >= 1")
        self.capacity = int(capacity)
        self.discrete = bool(discrete)
        self.obs = np.zeros((capacity, *obs_shape), dtype=obs_dtype)  # uint8 for pixels
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=obs_dtype)
        self.actions = np.zeros((capacity, *action_shape), dtype=np.int64 if discrete else np.float32)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.fields = self.FIELDS + (("discounts",) if discrete else ())
        if discrete:
            self.discounts = np.zeros(capacity, dtype=np.float32)
        self.pos = 0  # next slot to write
        self.size = 0  # number of valid transitions

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward, next_obs, terminated, discounts=None) -> None:
        """Store a batch of transitions (leading axis = batch) or a single one (``discounts``: DQN's only)."""
        if (discounts is None) == self.discrete:
            raise ValueError("discounts are given exactly for a discrete (DQN) replay")
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == self.obs.ndim - 1
        arrays = [obs, action, reward, next_obs, terminated] + ([discounts] if self.discrete else [])
        if single:
            arrays = [np.asarray(a)[None] for a in arrays]
        arrays = [np.asarray(a) for a in arrays]
        n = len(arrays[0])
        if n > self.capacity:  # only the newest `capacity` survive anyway
            arrays = [a[-self.capacity :] for a in arrays]
            n = self.capacity
        idx = (self.pos + np.arange(n)) % self.capacity
        for name, values in zip(self.fields, arrays):
            getattr(self, name)[idx] = values
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    FIELDS = ("obs", "actions", "rewards", "next_obs", "terminated")

    def state(self) -> dict:
        """The filled part only (compact), plus the write position."""
        return {
            "pos": self.pos,
            "size": self.size,
            "capacity": self.capacity,
            **{name: getattr(self, name)[: self.size].copy() for name in self.fields},
        }

    def load_state(self, state: dict) -> None:
        """Restore a state written by :meth:`state` into a buffer of the same capacity and shapes."""
        if state["capacity"] != self.capacity:
            raise ValueError(
                f"replay capacity mismatch: checkpoint has {state['capacity']}, this buffer {self.capacity}"
            )
        size = int(state["size"])
        for name in self.fields:
            if name not in state:
                raise ValueError(f"replay field {name!r} is missing (a {'DQN' if self.discrete else 'TD3'} replay)")
            data = np.asarray(state[name])
            target = getattr(self, name)
            if data.shape[1:] != target.shape[1:] or len(data) != size:
                raise ValueError(
                    f"replay field {name!r} has shape {data.shape}, expected ({size}, *{target.shape[1:]})"
                )
            target[:size] = data
        self.pos, self.size = int(state["pos"]), size

    def copy(self) -> SharedReplay:
        """An independent buffer of the same capacity with the same transitions and write position."""
        twin = SharedReplay(self.capacity, self.obs.shape[1:], self.actions.shape[1:], self.discrete, self.obs.dtype)
        for name in self.fields:
            getattr(twin, name)[: self.size] = getattr(self, name)[: self.size]
        twin.pos, twin.size = self.pos, self.size
        return twin

    def sample_indices(self, shape: int | tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
        """Uniform indices (with replacement) into the valid part of the buffer, an array of ``shape``."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay memory")
        return rng.integers(0, self.size, size=shape)

    def gather(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """Transitions at ``idx`` (any shape of integer indices)."""
        # np.take copies whole rows; measured about 2.5x faster than fancy indexing for (20, 100) indices.
        return {name: np.take(getattr(self, name), idx, axis=0) for name in self.fields}


def physical_memory() -> int:
    """Bytes of memory of this machine (a large number where the OS does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):
        return 2**62


def check_replay_memory(
    capacity: int, obs_dim: int, action_dim: int, task: str, buffers: int = 1, obs_bytes: int = 4
) -> None:
    """Refuse (ValueError, with the number) replays (``buffers`` of them) that would not fit in this machine's
    memory (``obs_bytes``: 1 for uint8 pixels, whose observation and next observation are stored whole)."""
    need = buffers * capacity * (2 * obs_dim * obs_bytes + (action_dim + 3) * 4)
    have = physical_memory()
    if need > have:
        what = "the replay" if buffers == 1 else f"{buffers} replays (shared_replay=False: one per member)"
        raise ValueError(
            f"invalid replay_capacity={capacity}: {what} would take {need / 2**30:.1f} GiB "
            f"for {task}, more than this machine's {have / 2**30:.1f} GiB"
        )
