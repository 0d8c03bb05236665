"""The on-disk replay journal: what was stored comes back, a cut-short tail is set aside."""

import numpy as np
import pytest

from app.storage.journal import Counters, JournalError, ReplayJournal
from learning.replay import ReplayMemory, Transition


def _transition(i: int) -> Transition:
    hm = np.zeros((128, 128), np.float32)
    hm[i % 100 : i % 100 + 10, 20:30] = 0.035
    return Transition(hm, i % 2, (i, 127 - i), i % 16, float(i % 2), hm * 2, 0, i % 3 == 0)


def _fill(path, n):
    journal = ReplayJournal(path)
    memory = ReplayMemory()
    for i in range(n):
        item = memory.add(_transition(i))
        journal.append(item, Counters(step=i + 1, episode=i // 2 + 1))
    return journal, memory


def test_journal_round_trip_with_reward_changes(tmp_path):
    journal, memory = _fill(tmp_path / "main.bin", 7)
    journal.set_reward(3, 0.25)
    journal.close()
    loaded_memory = ReplayMemory()
    loaded = ReplayJournal(tmp_path / "main.bin").load_into(loaded_memory)
    assert loaded.transitions == 7 and loaded.warning is None
    assert loaded.counters == Counters(step=7, episode=4)
    assert (
        loaded_memory._items[:3] == memory._items[:3]
        and loaded_memory._items[4:] == memory._items[4:]
    )
    assert loaded_memory.reward_of(3) == 0.25 and memory.reward_of(3) == 1.0
    batch = loaded_memory.sample(16, np.random.default_rng(0))
    assert batch.heightmaps.shape == (16, 128, 128) and batch.heightmaps.max() == pytest.approx(
        0.035
    )


@pytest.mark.parametrize("damage", ["truncate", "flip"])
def test_a_damaged_tail_is_set_aside_and_the_rest_kept(tmp_path, damage):
    path = tmp_path / "main.bin"
    journal, _ = _fill(path, 5)
    journal.close()
    size_4 = None
    data = path.read_bytes()
    # find where record 5 starts: load 4 transitions' worth by re-filling a 4-record journal
    j4, _ = _fill(tmp_path / "four.bin", 4)
    j4.close()
    size_4 = (tmp_path / "four.bin").stat().st_size
    if damage == "truncate":  # killed mid-write
        path.write_bytes(data[:-7])
    else:  # a flipped bit inside the last record
        bad = bytearray(data)
        bad[size_4 + 20] ^= 0x40
        path.write_bytes(bytes(bad))
    memory = ReplayMemory()
    loaded = ReplayJournal(path).load_into(memory)
    assert loaded.transitions == 4 and len(memory) == 4 and loaded.counters.step == 4
    assert "cut short or corrupt" in loaded.warning and str(path) in loaded.warning
    assert path.stat().st_size == size_4  # appending continues after the good records
    aside = list(tmp_path.glob("main.bin.damaged-*"))
    assert len(aside) == 1 and aside[0].stat().st_size == len(data) - size_4 - (
        7 if damage == "truncate" else 0
    )


def test_a_reward_change_for_a_missing_transition_is_an_error(tmp_path):
    journal, _ = _fill(tmp_path / "main.bin", 2)
    journal.set_reward(5, 1.0)
    journal.close()
    with pytest.raises(JournalError, match="refers to transition 5 of 2"):
        ReplayJournal(tmp_path / "main.bin").load_into(ReplayMemory())


def test_a_6dof_grasp_s_bins_come_back_and_older_records_still_read(tmp_path):
    """Kind-3 records carry the (z, phi, theta) bins; a journal of kind-1 records (written
    before 6-DOF grasps, the same fields without them) reads with zeros there."""
    import struct
    import zlib

    from app.storage import journal as jr

    path = tmp_path / "main.bin"
    journal, memory = ReplayJournal(path), ReplayMemory()
    t = _transition(5)
    six = Transition(**{**t.__dict__, "pose_bins": (35, 0, 15)})
    journal.append(memory.add(six), Counters(1, 1))
    old = memory.encode(_transition(6))
    head = jr._TRANSITION.pack(
        2,
        2,
        old.flag,
        *old.pixel,
        old.action_bin,
        old.reward,
        old.next_flag,
        int(old.done),
        old.primitive,
        len(old.heightmap),
        len(old.next_heightmap),
    )
    payload = head + old.heightmap + old.next_heightmap
    journal.close()
    with open(path, "ab") as f:
        f.write(struct.pack("<BII", jr.KIND_TRANSITION, len(payload), zlib.crc32(payload)))
        f.write(payload)
    loaded = ReplayMemory()
    assert ReplayJournal(path).load_into(loaded).transitions == 2
    assert loaded._items[0] == memory._items[0] and loaded._items[0].pose_bins == (35, 0, 15)
    assert loaded._items[1] == old and loaded._items[1].pose_bins == (0, 0, 0)
    batch = loaded.sample(8, np.random.default_rng(0))
    assert {tuple(b) for b in batch.pose_bins} <= {(35, 0, 15), (0, 0, 0)}
