"""Replay memory that keeps heightmaps compact: 0.1 mm uint16 + zlib (a few KB each).

A 128 x 128 float32 heightmap is 64 KB; a transition holds two. Quantised to 0.1 mm and
deflated, a mostly flat table scene takes 1-5 KB, inside the 40 KB per transition budget.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, replace

import numpy as np

HEIGHT_QUANTUM_M = 1e-4


def encode_heightmap(heightmap: np.ndarray) -> bytes:
    q = np.clip(np.rint(np.asarray(heightmap) / HEIGHT_QUANTUM_M), 0, 65535).astype("<u2")
    return zlib.compress(q.tobytes(), 1)


def decode_heightmap(blob: bytes, pixels: int) -> np.ndarray:
    q = np.frombuffer(zlib.decompress(blob), dtype="<u2").reshape(pixels, pixels)
    return q.astype(np.float32) * np.float32(HEIGHT_QUANTUM_M)


@dataclass(frozen=True)
class Transition:
    """One step of one policy, as the agent sees it (arrays, no robot types)."""

    heightmap: np.ndarray
    flag: int
    pixel: tuple[int, int]
    action_bin: int  # psi's bin of a grasping policy, the level of a planar one
    reward: float
    next_heightmap: np.ndarray
    next_flag: int
    done: bool
    primitive: int = 0
    # a 6-DOF grasp's (z, phi, theta) bins (learning.six_dof); zeros for every other policy
    pose_bins: tuple[int, int, int] = (0, 0, 0)


@dataclass(frozen=True)
class Batch:
    heightmaps: np.ndarray  # [B, H, W] float32
    flags: np.ndarray  # [B] float32
    pixels: np.ndarray  # [B, 2] int64
    action_bins: np.ndarray  # [B] int64: psi's bin (grasping policy) or the level (planar)
    rewards: np.ndarray  # [B] float32
    next_heightmaps: np.ndarray
    next_flags: np.ndarray
    dones: np.ndarray  # [B] float32
    # [B] float32: the discounted return to the end of each transition's episode, NaN where
    # the episode is not finished yet (only when `sample` is given a gamma)
    returns: np.ndarray | None = None
    pose_bins: np.ndarray | None = None  # [B, 3] int64: (z, phi, theta) bins of 6-DOF grasps


@dataclass(frozen=True)
class StoredTransition:
    """A transition as kept in memory and in the on-disk journal (heightmaps encoded)."""

    heightmap: bytes
    flag: int
    pixel: tuple[int, int]
    action_bin: int  # psi's bin of a grasping policy, the level of a planar one
    reward: float
    next_heightmap: bytes
    next_flag: int
    done: bool
    primitive: int
    pose_bins: tuple[int, int, int] = (0, 0, 0)

    @property
    def nbytes(self) -> int:
        return len(self.heightmap) + len(self.next_heightmap) + 64


def _as_stored(reward: float) -> float:
    """A reward as the journal keeps it (float32): a resumed memory is the same to the bit."""
    return float(np.float32(reward))


class ReplayMemory:
    def __init__(self, pixels: int = 128, capacity: int = 100_000) -> None:
        self.pixels = pixels
        self.capacity = capacity
        self._items: list[StoredTransition] = []
        self.added = 0  # transitions ever added; transition i sits at i % capacity

    def __len__(self) -> int:
        return len(self._items)

    @staticmethod
    def encode(t: Transition) -> StoredTransition:
        return StoredTransition(
            encode_heightmap(t.heightmap),
            int(t.flag),
            (int(t.pixel[0]), int(t.pixel[1])),
            int(t.action_bin),
            _as_stored(t.reward),
            encode_heightmap(t.next_heightmap),
            int(t.next_flag),
            bool(t.done),
            int(t.primitive),
            tuple(int(b) for b in t.pose_bins),
        )

    def add(self, t: Transition) -> StoredTransition:
        item = self.encode(t)
        self.add_stored(item)
        return item

    def add_stored(self, item: StoredTransition) -> int:
        """Appends (a ring buffer: the oldest is overwritten); returns the transition's index."""
        if len(self._items) < self.capacity:
            self._items.append(item)
        else:
            self._items[self.added % self.capacity] = item
        self.added += 1
        return self.added - 1

    def items(self) -> list[StoredTransition]:
        """The stored transitions, oldest first."""
        if self.added <= self.capacity:
            return list(self._items)
        k = self.added % self.capacity
        return self._items[k:] + self._items[:k]

    def set_reward(self, index: int, reward: float) -> None:
        """Change an earlier transition's reward (a relabel, or a bonus that came later)."""
        if not 0 <= index < self.added:
            raise IndexError(f"no transition {index}; {self.added} were added")
        if index < self.added - self.capacity:
            return  # already overwritten by the ring buffer
        pos = index % self.capacity
        self._items[pos] = replace(self._items[pos], reward=_as_stored(reward))

    def relabel_last(self, reward: float) -> None:
        """An operator corrected the last success label."""
        if not self._items:
            raise IndexError("replay memory is empty")
        self.set_reward(self.added - 1, reward)

    def reward_of(self, index: int) -> float:
        return self._items[index % self.capacity].reward

    def bytes_per_transition(self) -> float:
        return sum(i.nbytes for i in self._items) / max(len(self._items), 1)

    def episode_return(self, index: int, gamma: float) -> float:
        """r_i + gamma r_{i+1} + ... to the end of transition i's episode; NaN while that
        episode is unfinished. The next transition continues the episode only if it starts
        from this one's next state (a stop and resume between them starts a new one)."""
        total, discount = 0.0, 1.0
        while True:
            item = self._items[index % self.capacity]
            total += discount * item.reward
            if item.done:
                return total
            index += 1
            if index >= self.added:
                return float("nan")
            following = self._items[index % self.capacity]
            if (following.flag, following.heightmap) != (item.next_flag, item.next_heightmap):
                return float("nan")
            discount *= gamma

    def sample(
        self, batch_size: int, rng: np.random.Generator, return_gamma: float | None = None
    ) -> Batch:
        idx = rng.integers(0, len(self._items), size=batch_size)
        items = [self._items[i] for i in idx]
        px = self.pixels
        returns = None
        if return_gamma is not None:  # idx are positions; as indices they count from here
            first = max(0, self.added - self.capacity)
            index = [first + (int(i) - first) % self.capacity for i in idx]
            returns = np.array(
                [self.episode_return(i, return_gamma) for i in index], dtype=np.float32
            )
        return Batch(
            heightmaps=np.stack([decode_heightmap(i.heightmap, px) for i in items]),
            flags=np.array([i.flag for i in items], dtype=np.float32),
            pixels=np.array([i.pixel for i in items], dtype=np.int64),
            action_bins=np.array([i.action_bin for i in items], dtype=np.int64),
            rewards=np.array([i.reward for i in items], dtype=np.float32),
            next_heightmaps=np.stack([decode_heightmap(i.next_heightmap, px) for i in items]),
            next_flags=np.array([i.next_flag for i in items], dtype=np.float32),
            dones=np.array([i.done for i in items], dtype=np.float32),
            returns=returns,
            pose_bins=np.array([i.pose_bins for i in items], dtype=np.int64),
        )
