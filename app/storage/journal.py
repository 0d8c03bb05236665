"""The replay memory on disk: an append-only journal, one record per transition, flushed and
fsynced as it is written, so a session killed at any instant loses nothing it stored.

Record = kind (1 byte) | payload length (u32) | CRC-32 of the payload (u32) | payload.
Kinds: a transition (with the step and episode counters after it), or a reward change of an
earlier transition (an operator's relabel, or the main-pick bonus of a supporting episode).
Transitions are written as kind 3, which adds a 6-DOF grasp's (z, phi, theta) bins to kind
1's fields; journals of kind-1 records (written before 6-DOF grasps) read as before.
A record cut short by a kill is found by its length or CRC; reading stops there, and the
damaged tail is moved aside to `<name>.damaged-<offset>` (kept, never deleted).
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

from learning.replay import ReplayMemory, StoredTransition

_HEADER = struct.Struct("<BII")
_TRANSITION = struct.Struct("<qqBhhhfBBBII")
_POSE_BINS = struct.Struct("<BBB")
_REWARD = struct.Struct("<qf")
KIND_TRANSITION, KIND_REWARD, KIND_TRANSITION_6DOF = 1, 2, 3


class JournalError(Exception):
    """A replay journal that cannot be read; the message names the file."""


@dataclass(frozen=True)
class Counters:
    step: int = 0  # the policy's primitive count after the last stored transition
    episode: int = 0


@dataclass(frozen=True)
class Loaded:
    counters: Counters
    transitions: int
    warning: str | None  # set when a damaged tail was moved aside


class ReplayJournal:
    """Appends to `path`; `load_into` rebuilds a ReplayMemory from it."""

    def __init__(self, path: Path, fsync: bool = True) -> None:
        self.path = Path(path)
        self.fsync = fsync
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = None

    def _write(self, kind: int, payload: bytes) -> None:
        if self._file is None:
            self._file = open(self.path, "ab")
        self._file.write(_HEADER.pack(kind, len(payload), zlib.crc32(payload)) + payload)
        self._file.flush()
        if self.fsync:
            os.fsync(self._file.fileno())

    def append(self, item: StoredTransition, counters: Counters) -> None:
        head = _TRANSITION.pack(
            counters.step,
            counters.episode,
            item.flag,
            item.pixel[0],
            item.pixel[1],
            item.action_bin,
            item.reward,
            item.next_flag,
            int(item.done),
            item.primitive,
            len(item.heightmap),
            len(item.next_heightmap),
        ) + _POSE_BINS.pack(*item.pose_bins)
        self._write(KIND_TRANSITION_6DOF, head + item.heightmap + item.next_heightmap)

    def set_reward(self, index: int, reward: float) -> None:
        self._write(KIND_REWARD, _REWARD.pack(index, reward))

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def load_into(self, memory: ReplayMemory, repair: bool = True) -> Loaded:
        """Replays the journal into `memory` (which must be empty). A damaged tail is moved
        aside and cut off, unless `repair` is False (a reader that leaves the run as it is)."""
        if not self.path.exists():
            return Loaded(Counters(), 0, None)
        data = self.path.read_bytes()
        offset, counters, count = 0, Counters(), 0
        while offset < len(data):
            if offset + _HEADER.size > len(data):
                break
            kind, length, crc = _HEADER.unpack_from(data, offset)
            payload = data[offset + _HEADER.size : offset + _HEADER.size + length]
            if len(payload) < length or zlib.crc32(payload) != crc or kind not in (1, 2, 3):
                break
            if kind in (KIND_TRANSITION, KIND_TRANSITION_6DOF):
                counters = self._apply_transition(memory, payload, kind == KIND_TRANSITION_6DOF)
                count += 1
            else:
                index, reward = _REWARD.unpack(payload)
                if not 0 <= index < count:
                    raise JournalError(
                        f"{self.path}: a reward change refers to transition "
                        f"{index} of {count}; the journal is inconsistent"
                    )
                memory.set_reward(index, reward)
            offset += _HEADER.size + length
        warning = None
        if offset < len(data) and repair:
            aside = self.path.with_name(f"{self.path.name}.damaged-{offset}")
            aside.write_bytes(data[offset:])
            with open(self.path, "r+b") as f:
                f.truncate(offset)
            warning = (
                f"{self.path}: {len(data) - offset} bytes after transition {count} were "
                f"cut short or corrupt (a session killed mid-write); moved to {aside.name}"
            )
        return Loaded(counters, count, warning)

    @staticmethod
    def _apply_transition(memory: ReplayMemory, payload: bytes, six_dof: bool) -> Counters:
        (step, episode, flag, row, col, rot, reward, next_flag, done, primitive, n1, n2) = (
            _TRANSITION.unpack_from(payload)
        )
        start, pose_bins = _TRANSITION.size, (0, 0, 0)
        if six_dof:
            pose_bins = _POSE_BINS.unpack_from(payload, start)
            start += _POSE_BINS.size
        memory.add_stored(
            StoredTransition(
                payload[start : start + n1],
                flag,
                (row, col),
                rot,
                reward,
                payload[start + n1 : start + n1 + n2],
                next_flag,
                bool(done),
                primitive,
                pose_bins,
            )
        )
        return Counters(step, episode)
