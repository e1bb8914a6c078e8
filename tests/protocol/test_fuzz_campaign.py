"""20 000 frames of the fuzz campaign (``benchmarks/fuzz_campaign.py``: valid-CRC MAVLink 2
frames with mutated fields for every message the vehicle handles and a sample of others,
truncated payloads, byte-level mutations, over TCP and UDP) at a realtime vehicle: every
invariant holds, and no handler raised (an exception in a handler is a finding: each one the
campaign found became a test of its own)."""

from pathlib import Path

from benchmarks.fuzz_campaign import run_campaign
from tests.support import Processes, start_vehicle

FRAMES = 20_000
SEED = 20261223


def test_twenty_thousand_fuzzed_frames_change_nothing(processes: Processes, tmp_path: Path) -> None:
    vehicle = start_vehicle(processes, tmp_path / "vehicle.parm", [])  # realtime
    report = run_campaign(vehicle, FRAMES, SEED)
    assert report.problems == [], report.problems
    assert report.frames == FRAMES
    assert report.max_heartbeat_gap_s <= 2.0
    log = vehicle.log_path.read_text()
    assert "Traceback" not in log, log[log.index("Traceback") - 300 :][:3000]
