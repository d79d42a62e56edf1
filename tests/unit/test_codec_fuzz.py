"""The codec under property-based fuzzing (hypothesis): it never raises anything but CodecError and
never returns a message that breaks its own rules."""
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared import codec
from shared.codec import CodecError, Kind


# --- in-process: the decoder never raises anything but CodecError, never returns a bad message ---
def _check_decoded(m: codec.Message) -> None:
    names, ws = codec.FIELDS[m.kind][0], codec.widths(m.kind)
    assert 1 <= m.arms <= codec.MAX_ARMS and np.isfinite(m.sim_time_s)
    for n, width in zip(names, ws):
        a = m[n]
        assert a.shape == (m.arms, width) and not np.isinf(a).any()
        nan = np.isnan(a)
        if m.kind in codec.NAN_ROWS_ALLOWED:
            assert (nan.all(axis=1) | ~nan.any(axis=1)).all()
        else:
            assert not nan.any()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=400), st.sampled_from(list(Kind) + [None]), st.sampled_from([None, 1, 2]))
def test_decoder_on_random_bytes(raw, kind, arms):
    try:
        m = codec.decode(raw, kind, arms)
    except CodecError:
        return
    _check_decoded(m)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(list(Kind)), st.integers(1, 3), st.data())
def test_decoder_on_mutated_valid_messages(kind, arms, data):
    floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
    fields = [np.array(data.draw(st.lists(floats, min_size=arms * width, max_size=arms * width))).reshape(arms, width)
              for width in codec.widths(kind)]
    raw = bytearray(codec.encode(kind, 1, 0.0, *fields))
    for _ in range(data.draw(st.integers(0, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw) + 8))
    raw = bytes(raw[:cut]) + bytes(max(0, cut - len(raw)))
    try:
        m = codec.decode(raw, kind, arms)
    except CodecError:
        return
    _check_decoded(m)
