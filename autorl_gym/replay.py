"""The replay memory that the whole population shares (or, with ``shared_replay=False``, one per member)."""

from __future__ import annotations

import os

import numpy as np


class ReplayMemory:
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

    FIELDS = ("obs", "actions", "rewards", "next_obs", "terminated")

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
        self.obs_shape, self.action_shape = tuple(obs_shape), tuple(action_shape)
        self.obs_dtype = np.dtype(obs_dtype)
        self.actions = np.zeros((capacity, *action_shape), dtype=np.int64 if discrete else np.float32)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        if discrete:
            self.discounts = np.zeros(capacity, dtype=np.float32)
        self._allocate_observations()
        self.pos = 0  # next slot to write
        self.size = 0  # number of valid transitions
        self.written = 0  # transitions ever added to this object (what a mirror of it has seen: see cursor())
        self.loads = 0  # load_state() calls (a cursor from before one is stale)

    def _allocate_observations(self) -> None:
        self.obs = np.zeros((self.capacity, *self.obs_shape), dtype=self.obs_dtype)  # uint8 for pixels
        self.next_obs = np.zeros((self.capacity, *self.obs_shape), dtype=self.obs_dtype)
        self.fields = self.FIELDS + (("discounts",) if self.discrete else ())

    def __len__(self) -> int:
        return self.size

    def _batch(self, obs, action, reward, next_obs, terminated, discounts) -> list[np.ndarray]:
        """The arguments of :meth:`add` as arrays with a leading batch axis, at most ``capacity`` of the newest."""
        if (discounts is None) == self.discrete:
            raise ValueError("discounts are given exactly for a discrete (DQN) replay")
        arrays = [obs, action, reward, next_obs, terminated] + ([discounts] if self.discrete else [])
        arrays = [np.asarray(a) for a in arrays]
        if arrays[0].ndim == len(self.obs_shape):  # a single transition
            arrays = [a[None] for a in arrays]
        if len(arrays[0]) > self.capacity:  # only the newest `capacity` survive anyway
            arrays = [a[-self.capacity :] for a in arrays]
        return arrays

    def add(self, obs, action, reward, next_obs, terminated, discounts=None) -> None:
        """Store a batch of transitions (leading axis = batch) or a single one (``discounts``: DQN's only)."""
        arrays = self._batch(obs, action, reward, next_obs, terminated, discounts)
        self._write(dict(zip(self.FIELDS + ("discounts",), arrays)))

    def _write(self, rows: dict[str, np.ndarray]) -> None:
        """``rows`` (every name of :attr:`fields`, one leading batch axis) into the next slots of the ring."""
        n = len(rows["rewards"])
        idx = (self.pos + np.arange(n)) % self.capacity
        for name in self.fields:
            getattr(self, name)[idx] = rows[name]
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))
        self.written += n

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
                raise ValueError(f"replay field {name!r} is missing (a {self._kind()} replay)")
            data = np.asarray(state[name])
            target = getattr(self, name)
            if data.shape[1:] != target.shape[1:] or len(data) != size:
                raise ValueError(
                    f"replay field {name!r} has shape {data.shape}, expected ({size}, *{target.shape[1:]})"
                )
            target[:size] = data
        self.pos, self.size = int(state["pos"]), size
        self.written = size
        self.loads += 1

    def _kind(self) -> str:
        return "DQN" if self.discrete else "TD3"

    def spec(self) -> tuple:
        """What :func:`replay_from_spec` builds an empty twin of this buffer from."""
        return ("vectors", self.capacity, self.obs_shape, self.action_shape, self.discrete, self.obs_dtype.str)

    def copy(self) -> ReplayMemory:
        """An independent buffer of the same capacity with the same transitions and write position."""
        twin = replay_from_spec(self.spec())
        twin.load_state(self.state())
        return twin

    # ---------------------------------------------------------------- mirrors
    def cursor(self) -> tuple:
        """What a mirror of this buffer holds after a sync: pass it to :meth:`changes_since` at the next one."""
        return (id(self), self.loads, self.written, self.pos)

    def changes_since(self, cursor: tuple) -> dict | None:
        """What turns a mirror at ``cursor`` into a copy of this buffer now (:meth:`apply_changes`): the rows
        written since, in ring order; ``None`` where that is not possible (another buffer, a load since, the
        ring lapped): send the whole :meth:`state` then."""
        owner, loads, written, pos = cursor[:4]
        n = self.written - written
        if owner != id(self) or loads != self.loads or not 0 <= n < self.capacity:
            return None
        idx = (pos + np.arange(n)) % self.capacity
        return {"start": pos, "rows": {name: getattr(self, name)[idx] for name in self.fields}}

    def apply_changes(self, changes: dict) -> None:
        """Apply what :meth:`changes_since` returned (this buffer must be the mirror at that cursor)."""
        self.pos = int(changes["start"])
        self._write(changes["rows"])

    # ---------------------------------------------------------------- sampling
    def sample_indices(self, shape: int | tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
        """Uniform indices (with replacement) into the valid part of the buffer, an array of ``shape``."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay memory")
        return rng.integers(0, self.size, size=shape)

    def observations(self, idx: np.ndarray) -> np.ndarray:
        """The observations of the transitions at ``idx`` (any shape of integer indices)."""
        return np.take(self.obs, idx, axis=0)

    def gather(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """Transitions at ``idx`` (any shape of integer indices)."""
        # np.take copies whole rows, faster than fancy indexing.
        return {name: np.take(getattr(self, name), idx, axis=0) for name in self.fields}


class FrameReplay(ReplayMemory):
    """A :class:`ReplayMemory` of pixel observations that stores every frame once.

    An observation is a stack ``(k, H, W)`` of uint8 frames (Atari: the last 4
    screens), and consecutive observations share ``k - 1`` of them; storing each
    transition's two stacks whole keeps every frame ``2k`` times. Here a
    transition keeps, for ``obs`` and ``next_obs``, the serial numbers of its
    ``k`` frames in a ring of frames (:attr:`frames`); each batch given to
    :meth:`add` (one member's rollout of whole episodes) stores each distinct
    frame of the batch once (equal bytes, exactly). With a frame stack, a step
    adds one frame: about ``H * W`` bytes per transition instead of ``2k H W``.
    :meth:`gather` gives exactly the stacks that were added, and the transitions
    kept, their slots and the sampling are those of :class:`ReplayMemory`: only
    the memory differs.

    The ring of frames keeps every frame a live transition refers to: it grows
    (by half, relocating its frames) where a batch would overwrite one. Each
    transition records the oldest frame that it or any later transition of its
    batch uses, so the oldest live transition tells which frames are free.

    :param frame_capacity: frames the ring holds to begin with (default: ``capacity`` plus an eighth and one
        episode start's worth; it grows when needed). The array is allocated lazily by the OS, so the unused
        part of it costs no memory.
    """

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...],
        action_shape: tuple[int, ...] = (),
        discrete: bool = True,
        frame_capacity: int | None = None,
    ) -> None:
        if len(obs_shape) != 3:
            raise ValueError(f"invalid obs_shape={tuple(obs_shape)}: FrameReplay keeps stacks (k, H, W) of frames")
        self.frame_capacity = int(frame_capacity) if frame_capacity is not None else capacity + capacity // 8 + 64
        if self.frame_capacity < 2 * obs_shape[0]:
            raise ValueError(f"invalid frame_capacity={frame_capacity}: must hold two stacks ({2 * obs_shape[0]})")
        super().__init__(capacity, obs_shape, action_shape, discrete, np.uint8)

    def _allocate_observations(self) -> None:
        stack, height, width = self.obs_shape
        self.frames = np.zeros((self.frame_capacity, height, width), dtype=np.uint8)
        self.frame_count = 0  # serial number of the next frame; frame s lives at frames[s % frame_capacity]
        self.obs_frames = np.zeros((self.capacity, stack), dtype=np.int64)
        self.next_obs_frames = np.zeros((self.capacity, stack), dtype=np.int64)
        self.first_frame = np.zeros(self.capacity, dtype=np.int64)  # oldest frame of this row or later batch rows
        names = ("obs_frames", "actions", "rewards", "next_obs_frames", "terminated", "first_frame")
        self.fields = names + (("discounts",) if self.discrete else ())

    def _kind(self) -> str:
        return "pixel " + super()._kind()

    @property
    def live_frame(self) -> int:
        """Serial number of the oldest frame a stored transition refers to (:attr:`frame_count` when empty)."""
        if self.size == 0:
            return self.frame_count
        return int(self.first_frame[(self.pos - self.size) % self.capacity])

    def add(self, obs, action, reward, next_obs, terminated, discounts=None) -> None:
        obs, action, reward, next_obs, terminated, *rest = self._batch(
            obs, action, reward, next_obs, terminated, discounts
        )
        stacks = np.concatenate([np.asarray(obs, np.uint8), np.asarray(next_obs, np.uint8)], axis=1)
        n, k = len(stacks), self.obs_shape[0]
        if stacks.shape[1:] != (2 * k, *self.obs_shape[1:]):
            raise ValueError(f"observations of shape {np.shape(obs)[1:]}; this replay keeps {self.obs_shape}")
        # Each distinct frame of the batch (exactly equal bytes) gets one serial number, in order of appearance.
        flat = stacks.reshape(n * 2 * k, -1)
        first_seen: dict[bytes, int] = {}
        serials = np.empty(len(flat), dtype=np.int64)
        new_rows = []
        for i, frame in enumerate(flat):
            serial = first_seen.setdefault(frame.tobytes(), len(new_rows))
            if serial == len(new_rows):
                new_rows.append(i)
            serials[i] = serial
        serials = serials.reshape(n, 2 * k) + self.frame_count
        first = np.minimum.accumulate(serials.min(axis=1)[::-1])[::-1]
        # The oldest frame still used once this batch is in: that of the oldest transition that survives it.
        size_after = min(self.size + n, self.capacity)
        oldest = (self.pos + n - size_after) % self.capacity
        keep_from = int(first[0]) if size_after == n else int(self.first_frame[oldest])
        self._store_frames(flat[new_rows].reshape(-1, *self.obs_shape[1:]), keep_from)
        rows = dict(zip(("actions", "rewards", "terminated", "discounts"), [action, reward, terminated, *rest]))
        self._write({**rows, "obs_frames": serials[:, :k], "next_obs_frames": serials[:, k:], "first_frame": first})

    def _slots(self, start: int, stop: int) -> np.ndarray:
        """Where the frames of serial numbers ``start .. stop - 1`` live in the ring."""
        return np.arange(start, stop) % self.frame_capacity

    def _store_frames(self, new: np.ndarray, keep_from: int) -> None:
        """Append ``new`` frames; frames from serial ``keep_from`` on must survive (the ring grows if needed)."""
        need = self.frame_count + len(new) - keep_from
        if need > self.frame_capacity:
            self._resize(max(need, self.frame_capacity + self.frame_capacity // 2), keep_from)
        self._append_frames(new)

    def _append_frames(self, new: np.ndarray) -> None:
        self.frames[self._slots(self.frame_count, self.frame_count + len(new))] = new
        self.frame_count += len(new)

    def _resize(self, frame_capacity: int, keep_from: int) -> None:
        """A ring of ``frame_capacity`` frames holding the frames from serial ``keep_from`` on."""
        keep = np.arange(min(keep_from, self.frame_count), self.frame_count)
        frames = np.zeros((frame_capacity, *self.frames.shape[1:]), dtype=np.uint8)
        frames[keep % frame_capacity] = self.frames[keep % self.frame_capacity]
        self.frames, self.frame_capacity = frames, int(frame_capacity)

    def _stacks(self, name: str, idx: np.ndarray) -> np.ndarray:
        """The stacks of frames that field ``name`` (``obs_frames`` or ``next_obs_frames``) refers to at ``idx``."""
        return np.take(self.frames, np.take(getattr(self, name), idx, axis=0) % self.frame_capacity, axis=0)

    def gather(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        names = ("actions", "rewards", "terminated") + (("discounts",) if self.discrete else ())
        out = {name: np.take(getattr(self, name), idx, axis=0) for name in names}
        return {**out, "obs": self._stacks("obs_frames", idx), "next_obs": self._stacks("next_obs_frames", idx)}

    def observations(self, idx: np.ndarray) -> np.ndarray:
        return self._stacks("obs_frames", idx)

    def state(self) -> dict:
        """The transitions' fields (filled part) and the live frames in serial order, plus the counters."""
        return {
            **super().state(),
            "frame_capacity": self.frame_capacity,
            "frame_count": self.frame_count,
            "frames": self.frames[self._slots(self.live_frame, self.frame_count)],
        }

    def load_state(self, state: dict) -> None:
        if "frames" not in state:
            raise ValueError(
                "this replay state keeps whole observation stacks (written before frames were stored once); "
                "a pixel run cannot be resumed from it: start the run again"
            )
        super().load_state(state)
        frames = np.asarray(state["frames"])
        count = int(state["frame_count"])
        if frames.shape[1:] != self.frames.shape[1:] or len(frames) != count - self.live_frame:
            raise ValueError(f"replay frames have shape {frames.shape}, expected ({count - self.live_frame}, H, W)")
        frame_capacity = int(state["frame_capacity"])
        # each transition's two stacks hold at most 2 x stack frames; the ring grows by half when it must
        most = 3 * self.capacity * self.obs_shape[0] + len(frames)
        need = frame_capacity * int(np.prod(self.frames.shape[1:]))
        if not len(frames) <= frame_capacity <= most or need > physical_memory():
            raise ValueError(
                f"replay frame_capacity={frame_capacity:,}: must hold its {len(frames):,} frames and be at most "
                f"{most:,} for {self.capacity:,} transitions, in this machine's memory ({need / 2**30:.1f} GiB)"
            )
        self.frame_capacity = frame_capacity
        self.frames = np.zeros((self.frame_capacity, *self.frames.shape[1:]), dtype=np.uint8)
        self.frame_count = count
        self.frames[self._slots(self.live_frame, count)] = frames

    def spec(self) -> tuple:
        return ("frames", self.capacity, self.obs_shape, self.action_shape, self.discrete, self.frame_capacity)

    def cursor(self) -> tuple:
        return (*super().cursor(), self.frame_count)

    def changes_since(self, cursor: tuple) -> dict | None:
        changes = super().changes_since(cursor)
        if changes is None:
            return None
        frames_then = cursor[-1]
        if self.frame_count - frames_then > self.frame_capacity:
            return None
        frames = self.frames[self._slots(frames_then, self.frame_count)]
        return {**changes, "frame_capacity": self.frame_capacity, "frames": frames}

    def apply_changes(self, changes: dict) -> None:
        if changes["frame_capacity"] != self.frame_capacity:
            self._resize(changes["frame_capacity"], self.live_frame)
        self._append_frames(changes["frames"])
        super().apply_changes(changes)


def replay_from_spec(spec: tuple) -> ReplayMemory:
    """An empty replay of the kind and shapes ``spec`` (a replay's :meth:`~ReplayMemory.spec`) describes."""
    kind, capacity, obs_shape, action_shape, discrete, last = spec
    if kind == "frames":
        return FrameReplay(capacity, obs_shape, action_shape, discrete, frame_capacity=last)
    return ReplayMemory(capacity, obs_shape, action_shape, discrete, np.dtype(last))


def physical_memory() -> int:
    """Bytes of memory of this machine (a large number where the OS does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):
        return 2**62


def transition_bytes(obs_shape: tuple[int, ...], action_dim: int, pixels: bool = False) -> float:
    """Bytes one stored transition takes: float32 vectors ``obs`` and ``next_obs`` whole; for pixels
    (:class:`FrameReplay`, stacks ``(k, H, W)``) one new frame per transition (the frame-stack case: each step
    adds one screen; an eighth more for episode starts and the ring's slack) and the frames' serial numbers."""
    fields = (action_dim + 3) * 4
    if pixels:
        stack, height, width = obs_shape
        return height * width * 9 / 8 + 2 * stack * 8 + 8 + fields
    return 2 * int(np.prod(obs_shape)) * 4 + fields


def check_replay_memory(
    capacity: int, obs_shape: tuple[int, ...], action_dim: int, task: str, buffers: int = 1, pixels: bool = False
) -> None:
    """Refuse (ValueError, with the number) replays (``buffers`` of them) that would not fit in this machine's
    memory (:func:`transition_bytes` per transition)."""
    need = buffers * capacity * transition_bytes(obs_shape, action_dim, pixels)
    have = physical_memory()
    if need > have:
        what = "the replay" if buffers == 1 else f"{buffers} replays (shared_replay=False: one per member)"
        raise ValueError(
            f"invalid replay_capacity={capacity}: {what} would take {need / 2**30:.1f} GiB "
            f"for {task}, more than this machine's {have / 2**30:.1f} GiB"
        )
