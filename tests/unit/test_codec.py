import struct

import numpy as np
import pytest

from shared import codec
from shared.codec import CodecError, Kind


def _state(k=3, seq=7, t=1.25):
    rng = np.random.default_rng(0)
    return codec.encode(Kind.STATE, seq, t, *(rng.normal(size=(k, 6)) for _ in range(4)))


def test_round_trip_every_kind():
    rng = np.random.default_rng(1)
    for kind, (names, _) in codec.FIELDS.items():
        for k in (1, 4, 64):
            arrays = [rng.normal(size=(k, width)) for width in codec.widths(kind)]
            msg = codec.decode(codec.encode(kind, 2**40 + 3, 12.5, *arrays), kind, k)
            assert (msg.kind, msg.seq, msg.sim_time_s, msg.arms) == (kind, 2**40 + 3, 12.5, k)
            for name, a in zip(names, arrays):
                np.testing.assert_array_equal(msg[name], a)


def test_header_layout_is_little_endian_and_24_bytes():
    raw = codec.encode(Kind.TORQUE, 5, 0.5, np.arange(6.0))
    assert len(raw) == 24 + 48
    assert raw[:4] == b"AH\x02\x02"
    assert struct.unpack_from("<Q", raw, 4)[0] == 5
    assert struct.unpack_from("<d", raw, 12)[0] == 0.5
    assert struct.unpack_from("<H", raw, 20)[0] == 1
    assert struct.unpack_from("<6d", raw, 24) == tuple(np.arange(6.0))


@pytest.mark.parametrize("mutate, match", [
    (lambda b: b[:10], "shorter than"),
    (lambda b: b"XX" + b[2:], "magic"),
    (lambda b: b[:2] + bytes([9]) + b[3:], "schema version"),
    (lambda b: b[:3] + bytes([99]) + b[4:], "unknown message kind"),
    (lambda b: b[:3] + bytes([2]) + b[4:], "where STATE was expected"),
    (lambda b: b[:20] + struct.pack("<H", 0) + b[22:], "outside"),
    (lambda b: b[:20] + struct.pack("<H", 4) + b[22:], "is .* bytes"),
    (lambda b: b + b"\0" * 8, "is .* bytes"),
    (lambda b: b[:-8], "is .* bytes"),
    (lambda b: b[:12] + struct.pack("<d", float("nan")) + b[20:], "simulator time"),
    (lambda b: b[:24] + struct.pack("<d", float("nan")) + b[32:], "NaN or inf"),
    (lambda b: b[:24] + struct.pack("<d", float("inf")) + b[32:], "NaN or inf"),
])
def test_malformed_state_is_rejected(mutate, match):
    with pytest.raises(CodecError, match=match):
        codec.decode(mutate(_state()), Kind.STATE)


def test_wrong_arm_count_rejected():
    with pytest.raises(CodecError, match="K = 3 arms where 2"):
        codec.decode(_state(k=3), Kind.STATE, expected_arms=2)


def test_nan_rows_allowed_only_whole_and_only_for_some_kinds():
    q = np.zeros((2, 6))
    q[1] = np.nan
    msg = codec.decode(codec.encode(Kind.TARGET, 0, 0.0, q), Kind.TARGET)
    assert np.isnan(msg["q"][1]).all() and (msg["q"][0] == 0).all()
    q[0, 3] = np.nan
    q[1] = 0.0
    with pytest.raises(CodecError, match="partly NaN"):
        codec.decode(codec.encode(Kind.TARGET, 0, 0.0, q), Kind.TARGET)
    q[0] = np.inf
    with pytest.raises(CodecError, match="inf"):
        codec.decode(codec.encode(Kind.TELEPORT, 0, 0.0, q), Kind.TELEPORT)
    with pytest.raises(CodecError, match="NaN or inf"):
        codec.decode(codec.encode(Kind.TORQUE, 0, 0.0, np.full(6, np.nan)), Kind.TORQUE)


def test_encode_rejects_mismatched_fields():
    with pytest.raises(CodecError):
        codec.encode(Kind.STATE, 0, 0.0, np.zeros((2, 6)))
    with pytest.raises(CodecError):
        codec.encode(Kind.STATE, 0, 0.0, np.zeros((2, 6)), np.zeros((2, 6)), np.zeros((3, 6)), np.zeros((2, 6)))


def test_random_bytes_never_escape_as_other_errors():
    rng = np.random.default_rng(3)
    good = _state()
    for n in range(2000):
        raw = bytearray(good) if n % 2 else bytearray(rng.integers(0, 256, rng.integers(0, 200), dtype=np.uint8))
        if n % 2:
            for _ in range(3):
                raw[rng.integers(0, len(raw))] = rng.integers(0, 256)
        try:
            codec.decode(bytes(raw), Kind.STATE)
        except CodecError:
            pass


def test_a_sample_keeps_its_assignments_meta_columns():
    # posture id, job token and approach mask are the same columns in ASSIGN and SAMPLES: what the
    # collector assigned is read back where it was written
    assert (codec.META_POSTURE_ID, codec.META_TOKEN, codec.META_APPROACH) == (0, 1, 2)
    assert len({codec.META_POSTURE_ID, codec.META_TOKEN, codec.META_APPROACH, codec.META_SETTLE_TICKS,
                codec.META_SETTLED}) == 5
    meta = np.array([[7.0, 3.0, 0b101001, 0, 0, 0]])
    payload = np.array([[2.0, 0.05, 0.0, 0.08]])          # a payload row is (mass, CoG xyz): 4 wide
    assign = codec.decode(codec.encode(codec.Kind.ASSIGN, 0, 0.0, np.zeros((1, 6)), payload, meta), codec.Kind.ASSIGN)
    back = assign["meta"].copy()
    back[:, codec.META_SETTLE_TICKS], back[:, codec.META_SETTLED] = 120, 1
    z = np.zeros((1, 6))
    sample = codec.decode(codec.encode(codec.Kind.SAMPLES, 0, 0.0, z, z, z, assign["payload"], back, z),
                          codec.Kind.SAMPLES)
    np.testing.assert_array_equal(sample["meta"][:, :3], meta[:, :3])
    np.testing.assert_array_equal(sample["payload"], payload)
    for kind in (codec.Kind.PAYLOAD, codec.Kind.STATIC_REQUEST, codec.Kind.ASSIGN, codec.Kind.SAMPLES):
        names, _ = codec.FIELDS[kind]
        assert codec.widths(kind)[names.index("payload")] == 4, kind
