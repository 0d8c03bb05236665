"""The fault soak, short: a UR5e-backend `train block-push` against the device fakes with
faults of every kind injected and one kill -9; nothing lost, no wrong tool, no traceback."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_a_short_soak_recovers_or_escalates_every_fault_and_loses_nothing(tmp_path):
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "fault_soak.py"), "--steps", "10"]
        + ["--support-steps", "6", "--kills", "1", "--rate", "0.4", "--stuck", "0.2"]
        + ["--seed", "1", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=ROOT,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    soak = json.loads(done.stdout)
    injected = soak["faults_injected"]
    assert soak["faults_injected_total"] >= 10 and sum(v > 0 for v in injected.values()) >= 5
    assert soak["kills"] == 1
    assert soak["escalated_to_operator"]["other"] == 0  # every escalation a device's line
    assert all(
        e["line"].startswith("error: ") and "\n" not in e["line"] for e in soak["escalations"]
    )
    assert len(soak["escalations"]) < soak["faults_injected_total"] / 2  # most recovered alone
    journal = soak["transitions_journalled"]
    assert journal == {
        "main": {"transitions": 10, "executed": 10},
        "support": {"transitions": 6, "executed": 6},
    }
    assert soak["transitions_lost"] == 0 and soak["tracebacks"] == 0
    assert soak["moves"] > 50 and soak["moves_with_a_wrong_tcp_or_payload"] == 0
