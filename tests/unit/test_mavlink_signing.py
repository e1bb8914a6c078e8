"""MAVLink 2 signing of the vehicle without sockets: signatures against pymavlink's own signer
and checker (both ways), the replay rules, the secure-link and RADIO_STATUS exceptions,
SETUP_SIGNING's policy, the timestamp across reloads with the wall clock set back, and the key
file (mode 0600 from its first byte, atomic, never in a log or a STATUSTEXT)."""

from __future__ import annotations

import logging
import os
import stat
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from firmware_sim.autopilot import signing_file
from firmware_sim.autopilot.signing_file import (
    SigningFile,
    close_signing,
    open_signing,
    signing_file_for,
)
from firmware_sim.core.errors import ConfigError
from firmware_sim.mavlink.link import EndpointSpecError, _stamped, pack_frame, parse_endpoint
from firmware_sim.mavlink.signing import (
    DROP_REPORT_US,
    REPLAY_WINDOW_UNITS,
    SAVE_INTERVAL_UNITS,
    UNITS_PER_S,
    Admission,
    DropReason,
    Signing,
    SigningRecord,
    SigningService,
    timestamp_of,
)
from firmware_sim.parameters import parm

pytestmark = pytest.mark.unit

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
NOW_S = 1_800_000_000.0
"""A wall-clock time (2027) the tests' clocks start at."""


class Clock:
    """A wall clock a test moves by hand (forward, or back)."""

    def __init__(self, now_s: float = NOW_S) -> None:
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s


def vehicle_signing(key: bytes | None = KEY, clock: Clock | None = None) -> Signing:
    return Signing(SigningRecord(key, 0), wall_clock=clock or Clock())


def ground_station(key: bytes, timestamp: int, link_id: int = 0, system: int = 255) -> Any:
    """pymavlink's own signer, as MAVProxy and mavutil use it."""
    codec = mavlink2.MAVLink(None, srcSystem=system, srcComponent=190)
    codec.signing.secret_key = key
    codec.signing.sign_outgoing = True
    codec.signing.link_id = link_id
    codec.signing.timestamp = timestamp
    return codec


def pymavlink_checker(key: bytes) -> Any:
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    parser.signing.secret_key = key
    return parser


def param_set(codec: Any, value: float = 3.0) -> bytes:
    return bytes(mavlink2.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", value, 9).pack(codec))


def heartbeat_frame(sequence: int = 0) -> tuple[bytes, int]:
    """An unsigned HEARTBEAT as the vehicle packs it once, and its CRC_EXTRA."""
    message = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3)
    encoder = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    encoder.seq = sequence
    return bytes(message.pack(encoder)), message.crc_extra


# --- signatures, both ways ----------------------------------------------------------------------


def test_a_frame_the_vehicle_signs_verifies_with_pymavlinks_checker() -> None:
    signing = vehicle_signing()
    frame, crc_extra = heartbeat_frame()
    signed = _stamped(frame, 42, crc_extra, signing, link_id=3)
    assert len(signed) == len(frame) + 13 and signed[2] & mavlink2.MAVLINK_IFLAG_SIGNED
    messages = pymavlink_checker(KEY).parse_buffer(signed)
    assert [m.get_type() for m in messages] == ["HEARTBEAT"]
    message = messages[0]
    assert message.get_signed() and message._link_id == 3 and message.get_seq() == 42
    # With another key pymavlink refuses it.
    refused = pymavlink_checker(OTHER_KEY).parse_buffer(signed)
    assert [m.get_type() for m in refused] == ["BAD_DATA"], refused


def test_a_log_data_frame_packed_signed_verifies_with_pymavlink() -> None:
    signing = vehicle_signing()
    payload = bytes(4) + bytes((1, 0, 90)) + bytes(range(90))
    crc_extra = mavlink2.MAVLink_log_data_message.crc_extra
    frame = pack_frame(mavlink2.MAVLINK_MSG_ID_LOG_DATA, crc_extra, payload, 7, 1, 1, 2,
                       signing, 2)  # fmt: skip
    messages = pymavlink_checker(KEY).parse_buffer(frame)
    assert [m.get_type() for m in messages] == ["LOG_DATA"] and messages[0].get_signed()
    assert bytes(messages[0].data) == bytes(range(90)) and messages[0]._link_id == 2


def test_a_frame_pymavlink_signs_is_accepted_once_and_a_tampered_one_never() -> None:
    signing = vehicle_signing()
    frame = param_set(ground_station(KEY, signing.timestamp))
    tampered = bytearray(frame)
    tampered[12] ^= 0x01  # a payload byte: CRC and signature no longer hold together
    assert signing.check(bytes(tampered)) is DropReason.BAD_SIGNATURE
    assert signing.check(param_set(ground_station(OTHER_KEY, signing.timestamp))) is (
        DropReason.BAD_SIGNATURE
    )
    assert signing.check(frame) is None
    assert signing.check(frame) is DropReason.REPLAYED


def test_each_frame_the_vehicle_sends_has_a_newer_timestamp_even_with_the_clock_going_back() -> (
    None
):
    clock = Clock()
    signing = vehicle_signing(clock=clock)
    frame, crc_extra = heartbeat_frame()
    stamps = []
    for step in range(6):
        clock.now_s = NOW_S - 3600.0 * step  # an hour back each time
        signed = _stamped(frame, step, crc_extra, signing, 0)
        stamps.append(int.from_bytes(signed[-12:-6], "little"))
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps), stamps
    assert stamps[0] >= timestamp_of(NOW_S)


# --- replay rules ----------------------------------------------------------------------------


def test_a_stream_must_move_forward_and_streams_are_per_link_system_and_component() -> None:
    signing = vehicle_signing()
    start = signing.timestamp
    assert signing.check(param_set(ground_station(KEY, start + 100))) is None
    # Not newer than the stream's last: a replay, however the frame was made.
    assert signing.check(param_set(ground_station(KEY, start + 100))) is DropReason.REPLAYED
    assert signing.check(param_set(ground_station(KEY, start + 50))) is DropReason.REPLAYED
    # Another link id, or another system, is another stream with its own last timestamp.
    assert signing.check(param_set(ground_station(KEY, start + 60, link_id=1))) is None
    assert signing.check(param_set(ground_station(KEY, start + 60, system=254))) is None
    assert signing.check(param_set(ground_station(KEY, start + 101))) is None


def test_a_new_stream_may_start_at_most_a_minute_behind_the_vehicle() -> None:
    signing = vehicle_signing()
    now = signing.timestamp
    late = param_set(ground_station(KEY, now - REPLAY_WINDOW_UNITS - 10))
    assert signing.check(late) is DropReason.REPLAYED
    within = param_set(ground_station(KEY, now - REPLAY_WINDOW_UNITS + 10, link_id=4))
    assert signing.check(within) is None


def test_a_captured_frame_is_refused_after_a_restart_once_a_minute_old(tmp_path: Path) -> None:
    clock = Clock()
    key_file = SigningFile(tmp_path / "v.signing")
    first = Signing(wall_clock=clock, persist=key_file.write)
    first.setup(KEY, 0)
    captured = param_set(ground_station(KEY, first.timestamp))
    assert first.check(captured) is None
    first.save()
    clock.now_s += 61.0
    restarted = Signing(key_file.load(), wall_clock=clock)
    assert restarted.enabled
    assert restarted.check(captured) is DropReason.REPLAYED


def test_a_forged_frame_with_a_future_timestamp_does_not_block_the_genuine_stream() -> None:
    """pymavlink records a frame's timestamp before it checks the signature; we do not."""
    signing = vehicle_signing()
    start = signing.timestamp
    forged = param_set(ground_station(OTHER_KEY, start + 10**9))
    assert signing.check(forged) is DropReason.BAD_SIGNATURE
    assert signing.check(param_set(ground_station(KEY, start + 5))) is None
    # pymavlink's own checker, fed the same two frames, refuses the genuine one.
    checker = pymavlink_checker(KEY)
    checker.signing.timestamp = start
    checker.parse_buffer(forged)
    genuine = checker.parse_buffer(param_set(ground_station(KEY, start + 6)))
    assert [m.get_type() for m in genuine] == ["BAD_DATA"]


def test_an_accepted_timestamp_ahead_moves_the_vehicles_forward() -> None:
    signing = vehicle_signing()
    ahead = signing.timestamp + 500 * UNITS_PER_S
    assert signing.check(param_set(ground_station(KEY, ahead))) is None
    assert signing.next_timestamp() == ahead + 1


# --- the admission policy --------------------------------------------------------------------


def test_unsigned_frames_pass_only_on_a_secure_link_or_as_radio_status() -> None:
    signing = vehicle_signing()
    unsigned = param_set(mavlink2.MAVLink(None, srcSystem=255, srcComponent=190))
    radio = bytes(
        mavlink2.MAVLink_radio_status_message(200, 190, 90, 80, 50, 0, 0).pack(
            mavlink2.MAVLink(None, srcSystem=51, srcComponent=68)
        )
    )
    param_set_id = mavlink2.MAVLINK_MSG_ID_PARAM_SET
    assert signing.admit(unsigned, param_set_id, secure=False) is Admission.DROPPED
    assert signing.admit(unsigned, param_set_id, secure=True) is Admission.ALLOWED
    radio_id = mavlink2.MAVLINK_MSG_ID_RADIO_STATUS
    assert signing.admit(radio, radio_id, secure=False) is Admission.ALLOWED
    bad = param_set(ground_station(OTHER_KEY, signing.timestamp))
    assert signing.admit(bad, param_set_id, secure=False) is Admission.DROPPED
    assert signing.admit(bad, param_set_id, secure=True) is Admission.ALLOWED
    good = param_set(ground_station(KEY, signing.timestamp))
    assert signing.admit(good, param_set_id, secure=False) is Admission.VERIFIED
    assert signing.admit(good, param_set_id, secure=False) is Admission.DROPPED  # replayed
    counters = signing.counters
    assert counters.dropped == {
        DropReason.UNSIGNED: 1, DropReason.BAD_SIGNATURE: 1, DropReason.REPLAYED: 1,
        DropReason.STREAMS_FULL: 0,
    }  # fmt: skip
    assert (counters.signed_accepted, counters.unsigned_accepted) == (1, 3)


def test_endpoints_are_secure_by_default_when_tcp_and_as_the_suffix_says() -> None:
    assert parse_endpoint("tcpin:127.0.0.1:5760").secure
    assert not parse_endpoint("udpin:127.0.0.1:14550").secure
    assert parse_endpoint("udpout:127.0.0.1:14550,secure").secure
    assert not parse_endpoint("tcpin:127.0.0.1:5760,insecure").secure
    assert parse_endpoint("udpin:[::1]:14550,SECURE").host == "::1"
    with pytest.raises(EndpointSpecError, match=r"unknown option 'sekure' \(allowed: secure, "):
        parse_endpoint("udpin:127.0.0.1:14550,sekure")
    with pytest.raises(EndpointSpecError, match="twice"):
        parse_endpoint("udpin:127.0.0.1:14550,secure,insecure")


# --- SETUP_SIGNING ---------------------------------------------------------------------------


class Endpoint:
    def __init__(self, secure: bool) -> None:
        self.secure = secure


class FakePeer:
    def __init__(self, secure: bool) -> None:
        self.endpoint = Endpoint(secure)


def setup_message(key: bytes, timestamp: int, target: int = 1, signed: bool = False) -> Any:
    message = mavlink2.MAVLink_setup_signing_message(target, 1, list(key), timestamp)
    message._signed = signed
    return message


def service_with_texts(signing: Signing) -> tuple[SigningService, list[str]]:
    texts: list[str] = []
    return SigningService(
        signing, lambda severity, text, peer: texts.append(text), lambda: 1
    ), texts


def test_setup_signing_while_off_is_taken_from_any_link_and_the_zero_key_turns_it_off() -> None:
    signing = Signing(wall_clock=Clock())
    service, texts = service_with_texts(signing)
    service.handle_setup_signing(FakePeer(secure=False), setup_message(KEY, 0))
    assert signing.enabled and signing.is_current_key(KEY)
    service.handle_setup_signing(FakePeer(secure=False), setup_message(bytes(32), 0, signed=True))
    assert not signing.enabled
    assert texts == ["Signing on: unsigned input dropped", "Signing off"]


def test_setup_signing_while_on_needs_a_signature_or_a_secure_link() -> None:
    signing = vehicle_signing()
    service, texts = service_with_texts(signing)
    service.handle_setup_signing(FakePeer(secure=False), setup_message(OTHER_KEY, 0))
    assert signing.is_current_key(KEY), "an unsigned SETUP_SIGNING on an insecure link changed it"
    assert "refused: signing is on" in texts[-1]
    service.handle_setup_signing(FakePeer(secure=True), setup_message(OTHER_KEY, 0))
    assert signing.is_current_key(OTHER_KEY)
    service.handle_setup_signing(FakePeer(secure=False), setup_message(KEY, 0, signed=True))
    assert signing.is_current_key(KEY)


@pytest.mark.parametrize(
    ("key", "timestamp", "target", "reason"),
    [
        (KEY, 0, 0, "target system 0, this is system 1"),
        (KEY, 0, 7, "target system 7, this is system 1"),
        (bytes(32), 5, 1, "all-zero key turns signing off only with initial timestamp 0"),
        (KEY, 1 << 48, 1, "not a 48-bit number"),
    ],
)
def test_a_setup_signing_that_cannot_be_used_is_refused_saying_why(
    key: bytes, timestamp: int, target: int, reason: str
) -> None:
    signing = vehicle_signing(OTHER_KEY)
    service, texts = service_with_texts(signing)
    service.handle_setup_signing(FakePeer(secure=True), setup_message(key, timestamp, target))
    assert signing.is_current_key(OTHER_KEY)
    assert len(texts) == 1 and reason in texts[0] and texts[0].startswith("SETUP_SIGNING"), texts


def test_a_setup_that_cannot_be_saved_is_refused_and_changes_nothing() -> None:
    def full_disk(record: SigningRecord) -> None:
        raise OSError(28, "No space left on device")

    signing = Signing(wall_clock=Clock(), persist=full_disk)
    service, texts = service_with_texts(signing)
    service.handle_setup_signing(FakePeer(secure=True), setup_message(KEY, 0))
    assert not signing.enabled
    assert texts == ["SETUP_SIGNING refused: cannot save the key: No space left on device"]


def test_the_initial_timestamp_never_moves_the_vehicles_back() -> None:
    signing = Signing(wall_clock=Clock())
    before = signing.timestamp
    signing.setup(KEY, 12345)
    assert signing.timestamp == before
    signing.setup(KEY, before + 10 * UNITS_PER_S)
    assert signing.timestamp == before + 10 * UNITS_PER_S


def test_drops_are_told_at_most_once_a_second_of_vehicle_time() -> None:
    signing = vehicle_signing()
    service, texts = service_with_texts(signing)
    unsigned = param_set(mavlink2.MAVLink(None, srcSystem=255, srcComponent=190))
    replayed = param_set(ground_station(KEY, signing.timestamp))
    signing.admit(replayed, 23, secure=False)
    for _ in range(12):
        signing.admit(unsigned, 23, secure=False)
    signing.admit(replayed, 23, secure=False)
    signing.admit(param_set(ground_station(OTHER_KEY, signing.timestamp)), 23, secure=False)
    service.service(0)
    signing.admit(unsigned, 23, secure=False)
    service.service(DROP_REPORT_US - 1)
    service.service(DROP_REPORT_US)
    service.service(DROP_REPORT_US + 1)
    assert texts == [
        "Signing: 12 unsigned, 1 bad, 1 replayed dropped",
        "Signing: 1 unsigned dropped",
    ]


# --- persistence -----------------------------------------------------------------------------


def test_the_timestamp_never_goes_back_across_reloads_with_the_wall_clock_set_back(
    tmp_path: Path,
) -> None:
    clock = Clock()
    path = tmp_path / "params-1.signing"
    used: list[int] = []
    signing, key_file = open_signing(tmp_path / "params-1.parm")
    assert key_file is not None and key_file.path == path and not path.exists()
    signing._wall_clock = clock
    signing.setup(KEY, 0)
    for reload in range(4):
        # Run a while: 100 s of frames (the periodic save happens in its background writer).
        for _ in range(100):
            clock.now_s += 1.0
            used.append(signing.next_timestamp())
            signing.save_if_due()
        # Crash (no save at exit on odd rounds) or stop cleanly, then set the clock back a day.
        key_file.close()
        if reload % 2 == 0:
            close_signing(signing, key_file)
        clock.now_s -= 86400.0
        signing, key_file = open_signing(tmp_path / "params-1.parm")
        signing._wall_clock = clock
        assert signing.enabled
        assert signing.next_timestamp() > max(used), f"reload {reload} went back"
    assert oct(stat.S_IMODE(path.stat().st_mode)) == oct(0o600)


def test_the_timestamp_is_saved_every_save_interval_of_it_while_on(tmp_path: Path) -> None:
    clock = Clock()
    saved: list[int] = []
    signing = Signing(wall_clock=clock, persist=lambda record: saved.append(record.timestamp))
    signing.next_timestamp()
    clock.now_s += 100.0
    signing.next_timestamp()
    assert not signing.save_if_due() and saved == [], "saved while signing was off"
    signing.setup(KEY, 0)
    assert len(saved) == 1
    interval_s = SAVE_INTERVAL_UNITS / UNITS_PER_S
    clock.now_s += interval_s - 1.0
    signing.next_timestamp()
    assert not signing.save_if_due()
    clock.now_s += 1.0
    signing.next_timestamp()
    assert signing.save_if_due() and saved[-1] - saved[0] >= SAVE_INTERVAL_UNITS


def test_the_key_file_is_0600_from_its_first_byte_even_replacing_a_0644_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "v.signing"
    modes: list[int] = []
    real_replace = os.replace

    def watching_replace(source: str, target: str) -> None:
        modes.append(stat.S_IMODE(os.stat(source).st_mode))
        real_replace(source, target)

    monkeypatch.setattr(parm.os, "replace", watching_replace)
    old_umask = os.umask(0)
    try:
        path.write_text("old\n")
        path.chmod(0o644)
        SigningFile(path).write(SigningRecord(KEY, 5))
        SigningFile(tmp_path / "new.signing").write(SigningRecord(KEY, 5))
    finally:
        os.umask(old_umask)
    assert modes == [0o600, 0o600], [oct(m) for m in modes]
    for written in (path, tmp_path / "new.signing"):
        assert stat.S_IMODE(written.stat().st_mode) == 0o600
        assert SigningFile(written).load() == SigningRecord(KEY, 5)


def test_other_files_keep_the_mode_of_the_file_they_replace(tmp_path: Path) -> None:
    path = tmp_path / "a.parm"
    parm.atomic_write_text(path, "A 1\n")
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    path.chmod(0o640)
    parm.atomic_write_text(path, "A 2\n")
    assert stat.S_IMODE(path.stat().st_mode) == 0o640


def test_a_failed_key_write_leaves_the_old_file_whole_and_no_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "v.signing"
    key_file = SigningFile(path)
    key_file.write(SigningRecord(KEY, 5))
    before = path.read_bytes()

    def failing_replace(source: str, target: str) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(parm.os, "replace", failing_replace)
    with pytest.raises(OSError, match=r"cannot write signing key file .*disk full"):
        key_file.write(SigningRecord(OTHER_KEY, 9))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.signing"]


def test_a_key_file_others_may_read_or_a_malformed_one_is_refused_naming_it(
    tmp_path: Path,
) -> None:
    path = signing_file_for(tmp_path / "params-1.parm")
    path.write_text(signing_file.format_record(SigningRecord(KEY, 5)))
    path.chmod(0o644)
    with pytest.raises(ConfigError, match=r"params-1.signing is readable by others \(mode 0644\)"):
        SigningFile(path).load()
    for text, problem in (
        ("key 00ff\ntimestamp 5\n", "params-1.signing:1: the signing key has 2 bytes, not 32"),
        (f"key {KEY.hex()}\n", "no timestamp line"),
        (f"key {KEY.hex()}\ntimestamp -3\n", ":2: timestamp is not a whole number"),
        (f"key {bytes(32).hex()}\ntimestamp 3\n", "the all-zero key"),
        ("colour blue\n", ":1: expected 'key HEX' or 'timestamp N'"),
    ):
        path.write_text(text)
        path.chmod(0o600)
        with pytest.raises(ConfigError, match=problem):
            SigningFile(path).load()


def test_the_key_is_never_in_a_text_a_log_line_a_repr_or_an_error(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    secrets = (KEY.hex(), KEY.hex().upper(), repr(KEY), repr(list(KEY)))
    signing, key_file = open_signing(tmp_path / "params-1.parm")
    service, texts = service_with_texts(signing)
    peer = FakePeer(secure=True)
    service.handle_setup_signing(peer, setup_message(KEY, 0))
    service.handle_setup_signing(peer, setup_message(KEY, 0, target=9))
    service.handle_setup_signing(FakePeer(secure=False), setup_message(OTHER_KEY, 0))
    signing.admit(param_set(mavlink2.MAVLink(None)), 23, secure=False)
    service.service(0)
    close_signing(signing, key_file)
    restarted, _ = open_signing(tmp_path / "params-1.parm")
    path = tmp_path / "params-1.signing"
    path.chmod(0o644)
    with pytest.raises(ConfigError) as refused:
        open_signing(tmp_path / "params-1.parm")
    said = [*texts, caplog.text, repr(signing.record()), repr(restarted), str(refused.value)]
    assert len(texts) == 4, texts
    for text in said:
        for secret in secrets:
            assert secret not in text, f"the key appears in {text!r}"


def test_the_clients_log_data_fast_path_checks_signatures_with_a_key() -> None:
    from gcs_tools.framing import FrameReader

    signing = vehicle_signing()
    payload = bytes(4) + bytes((1, 0, 90)) + bytes(range(90))
    crc_extra = mavlink2.MAVLink_log_data_message.crc_extra
    log_id = mavlink2.MAVLINK_MSG_ID_LOG_DATA
    signed = [pack_frame(log_id, crc_extra, payload, i, 1, 1, 2, signing, 1) for i in range(3)]
    unsigned = pack_frame(log_id, crc_extra, payload, 3, 1, 1, 2)
    reader = FrameReader(pymavlink_checker(KEY))
    reader.codec.signing.allow_unsigned_callback = lambda mav, message_id: False  # as the Link's
    got = reader.feed(signed[0] + signed[1] + signed[0] + unsigned + signed[2])
    assert [(m.get_type(), m.get_signed()) for m in got] == [("LOG_DATA", True)] * 3
    assert reader.codec.signing.reject_count == 2  # the replayed frame and the unsigned one
    wrong = FrameReader(pymavlink_checker(OTHER_KEY))
    assert wrong.feed(signed[0]) == [] and wrong.codec.signing.reject_count == 1
    keyless = FrameReader(mavlink2.MAVLink(None))
    assert [m.get_type() for m in keyless.feed(unsigned + signed[0])] == ["LOG_DATA"] * 2
