"""Wire messages and key expressions."""

from __future__ import annotations

import math

import msgpack
import pytest

from faults.corruption import apply_flips
from protocol.wire import keys
from protocol.wire.messages import (Command, Control, Frame, Progress, Rejected, Round, Sense,
                                    State, Stats, decode, encode, new_run_key, seal)

KEY = bytes(range(32))
WHERE = "fleet/test-run/robot/r2/state"
"""The key expression these messages are made for and taken on (the tag covers it)."""

SAMPLES = [
    Sense("world", 1, 1.5, 7, 0.175, (1.0, -2.0, 0.3), (0.25, -0.5), False, 0.6, True,
          ["r1", "r2"]),
    State("r2", 3, 1.5, 7, 2, (0.1, 0.2), (-0.3, 0.4), 0.5),
    Command("r1", 9, 1.5, 7, 1, 0.2, -1.1, (0.3, 0.1), 0.25, 0.146, (4.0, 0.0), [0.2, 0.3],
            [0.0, 0.1]),
    Frame("world", 5, 1.5, 7, 0.175, [0.0, 1.0, 0.3], [0.1, 0.2], [0.3, -0.1], [0.5], [0.2],
          (1.0, 2.0), [], [], [40.0], ["r2"]),
    Round("world", 2, 1.5, 7, 3),
    Control("orchestrator", 1, 1.5, "start", -1),
    Progress("world", 4, 1.5, 100, 8000, "running", ""),
    Stats("r3", 1, 1.5, '{"sent": {}}'),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.TYPE)
def test_round_trip(msg) -> None:
    assert decode(encode(msg, KEY, WHERE), type(msg), msg.sender, KEY, WHERE) == msg


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.TYPE)
def test_a_message_is_valid_on_its_own_key_expression_only(msg) -> None:
    """The tag covers the key expression: a message made for one key and put on another (a
    sensing of r1's on r2's key, a state of r2's on r1's) is rejected as a forgery is, on
    keys that differ in one robot's name, one character, or a trailing slash."""
    made_for = keys.sense("run-a1", "r1")
    payload = encode(msg, KEY, made_for)
    assert decode(payload, type(msg), msg.sender, KEY, made_for) == msg
    for elsewhere in (keys.sense("run-a1", "r2"), keys.sense("run-a2", "r1"),
                      keys.state("run-a1", "r1"), made_for + "/", made_for[:-1]):
        out = decode(payload, type(msg), msg.sender, KEY, elsewhere)
        assert isinstance(out, Rejected) and out.reason == "auth", elsewhere


def _raw(msg) -> dict:
    return msgpack.unpackb(encode(msg, KEY, WHERE)[:-20], raw=False)


def _reason(body, expected=State, sender="r2") -> str:
    out = decode(seal(msgpack.packb(body), KEY, WHERE) if isinstance(body, dict) else body,
                 expected, sender, KEY, WHERE)
    assert isinstance(out, Rejected), out
    return out.reason


STATE = SAMPLES[1]


@pytest.mark.parametrize("mutate, reason", [
    (lambda b: b.update(version=1), "version"),
    (lambda b: b.update(type="cmd"), "type"),
    (lambda b: b.pop("h"), "shape"),
    (lambda b: b.update(extra=1), "shape"),
    (lambda b: b.update(alpha_v=[0.1]), "shape"),
    (lambda b: b.update(alpha_v=[0.1, 0.2, 0.3]), "shape"),
    (lambda b: b.update(alpha_dot="fast"), "shape"),
    (lambda b: b.update(step=1.5), "type"),
    (lambda b: b.update(step=True), "type"),
    (lambda b: b.update(h="0.5"), "type"),
    (lambda b: b.update(h=math.nan), "non_finite"),
    (lambda b: b.update(alpha_v=[math.inf, 0.0]), "non_finite"),
    (lambda b: b.update(sender="r9"), "sender"),
])
def test_malformed_state_is_rejected(mutate, reason) -> None:
    body = _raw(STATE)
    mutate(body)
    assert _reason(body) == reason


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\x93\x01\x02\x03", b"garbage" * 10,
                                     msgpack.packb([1, 2, 3]), msgpack.packb({(1, 2): 3},
                                                                             use_bin_type=True)])
def test_garbage_is_rejected_not_raised(payload) -> None:
    assert _reason(payload) in ("malformed", "checksum")
    assert _reason(seal(payload, KEY, WHERE)) == "malformed"


@pytest.mark.parametrize("msg", SAMPLES[:3], ids=lambda m: m.TYPE)
def test_every_single_bit_flip_is_rejected(msg) -> None:
    """A flip inside a float would decode to a valid wrong number: the checksum catches it."""
    raw = encode(msg, KEY, WHERE)
    for bit in range(8 * len(raw)):
        out = decode(apply_flips(raw, (bit,)), type(msg), msg.sender, KEY, WHERE)
        assert isinstance(out, Rejected) and out.reason == "checksum", bit


def test_random_two_and_three_bit_flips_are_rejected() -> None:
    import numpy as np
    rng = np.random.default_rng(7)
    raw = encode(SAMPLES[2], KEY, WHERE)
    for _ in range(3000):
        bits = tuple(int(b) for b in rng.choice(8 * len(raw), size=int(rng.integers(2, 4)),
                                                replace=False))
        out = decode(apply_flips(raw, bits), Command, "r1", KEY, WHERE)
        assert isinstance(out, Rejected) and out.reason == "checksum", bits


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.TYPE)
def test_a_message_made_without_the_run_key_is_rejected_as_auth(msg) -> None:
    """Correctly encoded with the project's own encoder and a valid CRC-32, but another key
    (another run, or an intruder who has none): rejected, whatever it says."""
    for other in (new_run_key(), bytes(32), KEY[:-1] + b"\x00"):
        out = decode(encode(msg, other, WHERE), type(msg), msg.sender, KEY, WHERE)
        assert isinstance(out, Rejected) and out.reason == "auth", other
    body = _raw(msg)
    forged = msgpack.packb(body)
    import hashlib
    import zlib
    for guess in (b"\x00" * 16, hashlib.blake2b(forged, digest_size=16).digest()):
        signed = forged + guess      # an unkeyed hash or zeros in place of the tag
        out = decode(signed + zlib.crc32(signed).to_bytes(4, "big"), type(msg), msg.sender,
                     KEY, WHERE)
        assert isinstance(out, Rejected) and out.reason == "auth"


def test_a_forged_message_with_a_valid_checksum_still_meets_every_field_check() -> None:
    body = _raw(STATE)
    body["alpha_v"] = [math.inf, 0.0]
    assert _reason(body) == "non_finite"


def test_keys() -> None:
    assert keys.state("run-1", "r2") == "fleet/run-1/robot/r2/state"
    assert keys.robot_of(keys.command("run-1", "r10")) == "r10"
    assert keys.robot_of(keys.control("run-1")) is None
    assert keys.last_chunk(keys.alive("run-1", "world")) == "world"
    with pytest.raises(ValueError):
        keys.sense("Run/1", "r1")


def test_percentile_matches_numpy() -> None:
    import numpy as np

    from protocol.shell import percentile
    values = sorted(np.random.default_rng(1).exponential(size=101).tolist())
    for q in (0, 50, 90, 99, 100):
        assert percentile(values, q) == pytest.approx(float(np.percentile(values, q)))
    assert percentile([3.0], 99) == 3.0


def test_user_zenoh_config_is_the_base_and_endpoints_go_on_top(tmp_path) -> None:
    from protocol.session.transport import check_user_config, session_config
    good = tmp_path / "z.json5"
    good.write_text("{ mode: 'peer', scouting: { multicast: { enabled: false } }, }")
    config = session_config(["tcp/127.0.0.1:7000"], ["tcp/127.0.0.1:7001"], user_config=good)
    assert "tcp/127.0.0.1:7000" in config.get_json("listen/endpoints")
    assert "tcp/127.0.0.1:7001" in config.get_json("connect/endpoints")
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert check_user_config(good) is None
    bad = tmp_path / "bad.json5"
    bad.write_text("{ modee: 'peer' }")
    assert "modee" in check_user_config(bad)
    assert check_user_config(tmp_path / "missing.json5") == "no such file"
    for key in ("listen", "connect"):       # the run would have to override them: refused
        with_endpoints = tmp_path / f"{key}.json5"
        with_endpoints.write_text(f"{{ mode: 'peer', {key}: {{ endpoints: ['tcp/127.0.0.1:7999'] "
                                  "} }")
        problem = check_user_config(with_endpoints)
        assert problem is not None and f"{key}/endpoints" in problem and "remove" in problem


def test_default_config_is_peer_with_multicast_off() -> None:
    from protocol.session.transport import session_config
    config = session_config(["tcp/127.0.0.1:7000"], [])
    assert config.get_json("mode") == '"peer"'
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("scouting/gossip/enabled") == "false"


@pytest.mark.parametrize("command, present, started, expected", [
    ("start", True, False, None), ("stop", True, False, None), ("stop", True, True, None),
    ("start", True, True, "unexpected"), ("reboot", True, True, "unexpected"),
    ("start", False, False, "sender_absent"), ("stop", False, True, "sender_absent")])
def test_control_is_taken_from_a_present_orchestrator_once_per_start(
        command, present, started, expected) -> None:
    from protocol.wire.admission import control_verdict
    assert control_verdict(command, sender_present=present, started=started) == expected


@pytest.mark.parametrize("command", ["start", "stop", "hold", "release"])
def test_a_control_message_is_taken_once_in_order(command) -> None:
    """A captured control message put again (a `hold` would hold the run again) or one from
    before the last taken is a duplicate; the next one is taken."""
    from protocol.wire.admission import control_verdict
    for seq, last, expected in ((3, 3, "duplicate"), (2, 3, "duplicate"), (4, 3, None)):
        assert control_verdict(command, sender_present=True, started=False, seq=seq,
                               last_seq=last) == expected


def test_admission_bounds_each_key_to_one_message_per_step_and_round_in_order() -> None:
    from protocol.wire.admission import Admission
    a = Admission(steps=10, max_round=3)
    assert a.admit("k", 0, 1, latest_allowed=1) is None
    assert a.admit("k", 0, 1, latest_allowed=1) == "duplicate"
    assert a.admit("k", 2, 1, latest_allowed=1) == "ahead"
    assert a.admit("k", 1, 2, latest_allowed=1) is None
    assert a.admit("k", 1, 1, latest_allowed=1) == "stale"
    assert a.admit("k", 10, 1, latest_allowed=None) == "out_of_range"
    assert a.admit("k", 5, 4, latest_allowed=None) == "out_of_range"
    assert a.admit("other", 0, 1, latest_allowed=0) is None     # per key


def test_admission_takes_exactly_what_verdict_takes() -> None:
    """`admit` writes the accepting case out for speed: it must agree with `verdict` on every
    step, round, newest and latest, edges included."""
    import itertools
    from protocol.wire.admission import Admission, verdict
    cases = itertools.product(range(-1, 5), range(0, 4), [None, (1, 1), (1, 2), (2, 1)],
                              [None, 0, 1, 2, 5])
    for step, round_, newest, latest in cases:
        a = Admission(steps=4, max_round=2)
        if newest is not None:
            a.newest["k"] = newest
        expected = verdict(step, round_, steps=4, max_round=2, newest=newest,
                           latest_allowed=latest)
        assert a.admit("k", step, round_, latest) == expected, (step, round_, newest, latest)
        assert a.newest.get("k") == (newest if expected else (step, round_))
