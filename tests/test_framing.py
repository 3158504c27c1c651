"""Wire-protocol framing (docs/wire-protocols.md): round trips, escapes, corrupt streams, counters."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.framing import (
    END,
    ESCAPE,
    START,
    DecoderStats,
    Protocol1Decoder,
    Protocol2Decoder,
    RawFrame,
    ValueFrame,
    encode_protocol1,
    encode_protocol2,
    make_decoder,
)

COUNTS = st.tuples(*[st.integers(0, 4095)] * 6)
COUNTER = st.integers(0, 255)
SPECIAL = (START, ESCAPE, END)
PLAIN = (100, 200, 300, 400, 500, 600)


def feed_all(decoder, chunks):
    """Feed every chunk in turn and return all frames decoded."""
    out = []
    for chunk in chunks:
        out.extend(decoder.feed(chunk))
    return out


def split_at(data: bytes, cuts: list[int]) -> list[bytes]:
    """Cut data at the given offsets (any order, duplicates allowed)."""
    points = sorted({min(c, len(data)) for c in cuts})
    pieces, prev = [], 0
    for p in points + [len(data)]:
        pieces.append(data[prev:p])
        prev = p
    return pieces


def counts_with_byte(pair: int, pos: int, byte: int) -> tuple[int, ...]:
    """Counts whose packed payload holds `byte` at position `pos` of channel pair `pair`."""
    if pos == 0:
        a, b = byte, 0x111
    elif pos == 1:
        a, b = 0x111, byte
    else:
        a, b = (byte >> 4) << 8 | 0x11, (byte & 0x0F) << 8 | 0x11
    counts = list(PLAIN)
    counts[2 * pair], counts[2 * pair + 1] = a, b
    return tuple(counts)


# --- protocol 1: round trips ---------------------------------------------------------


@given(COUNTS, st.one_of(st.none(), COUNTER))
def test_protocol1_round_trip_both_variants(counts, counter):
    decoder = Protocol1Decoder()
    assert decoder.feed(encode_protocol1(counts, counter)) == [RawFrame(counts, counter)]
    assert decoder.variant == (9 if counter is None else 10)
    assert decoder.stats.errors == 0


@given(
    st.lists(COUNTS, min_size=1, max_size=20),
    st.booleans(),
    st.integers(0, 255),
    st.lists(st.integers(0, 300)),
)
def test_protocol1_stream_split_anywhere_decodes_every_frame(frames, with_counter, first, cuts):
    counters = [(first + i) & 0xFF if with_counter else None for i in range(len(frames))]
    stream = b"".join(encode_protocol1(c, n) for c, n in zip(frames, counters, strict=False))
    decoder = Protocol1Decoder()
    got = feed_all(decoder, split_at(stream, cuts))
    assert got == [RawFrame(c, n) for c, n in zip(frames, counters, strict=False)]
    assert decoder.stats.as_dict() == DecoderStats(frames=len(frames)).as_dict()


def test_protocol1_wire_bytes_match_the_spec_layout():
    # ax = ay = 0xFFF packs to FF FF FF, every one escaped as F0 0F.
    wire = encode_protocol1((0xFFF, 0xFFF, 0x123, 0x456, 0x000, 0xABC))
    assert wire == bytes(
        [0xFF, 0xF0, 0x0F, 0xF0, 0x0F, 0xF0, 0x0F, 0x23, 0x56, 0x14, 0x00, 0xBC, 0x0A, 0xFC]
    )
    assert encode_protocol1(PLAIN, 0xFC)[:3] == bytes([0xFF, 0xF0, 0x0C])


# --- protocol 1: escapes ---------------------------------------------------------------


@pytest.mark.parametrize("byte", SPECIAL)
@pytest.mark.parametrize("pair", range(3))
@pytest.mark.parametrize("pos", range(3))
@pytest.mark.parametrize("counter", [None, 7])
def test_special_byte_in_payload_is_escaped_and_round_trips(byte, pair, pos, counter):
    counts = counts_with_byte(pair, pos, byte)
    wire = encode_protocol1(counts, counter)
    assert bytes([ESCAPE, byte & 0x0F]) in wire
    assert wire[1:-1].count(START) == wire[1:-1].count(END) == 0
    assert Protocol1Decoder().feed(wire) == [RawFrame(counts, counter)]


@pytest.mark.parametrize("counter", SPECIAL)
def test_special_byte_as_counter_round_trips(counter):
    wire = encode_protocol1(PLAIN, counter)
    assert wire[1:3] == bytes([ESCAPE, counter & 0x0F])
    assert Protocol1Decoder().feed(wire) == [RawFrame(PLAIN, counter)]


@pytest.mark.parametrize(
    "bad",
    [
        bytes([0xFF, 0xF0, 0x01]) + bytes(9) + bytes([0xFC]),  # escape + invalid byte
        bytes([0xFF, 0xF0, 0xF0, 0x00]) + bytes(8) + bytes([0xFC]),  # escape + escape
        bytes([0xFF]) + bytes(9) + bytes([0xF0, 0xFC]),  # escape + end byte
        bytes([0xFF]) + bytes(9) + bytes([0xF0]),  # escape + start byte (the good frame's)
    ],
)
def test_invalid_escape_is_counted_and_next_frame_decodes(bad):
    decoder = Protocol1Decoder()
    good = encode_protocol1(PLAIN, 3)
    assert decoder.feed(bad + good) == [RawFrame(PLAIN, 3)]
    assert decoder.stats.bad_escape == 1
    assert decoder.stats.errors == 1


# --- protocol 1: corrupt streams -------------------------------------------------------


def test_leading_garbage_is_counted_and_first_frame_decodes():
    decoder = Protocol1Decoder()
    garbage = bytes([0x00, 0xFC, 0x12, 0xF0, 0x0F])
    assert decoder.feed(garbage + encode_protocol1(PLAIN, 0)) == [RawFrame(PLAIN, 0)]
    assert decoder.stats.garbage_bytes == len(garbage)
    assert decoder.stats.errors == 0


def test_bytes_between_frames_are_garbage():
    decoder = Protocol1Decoder()
    frame = encode_protocol1(PLAIN)
    assert decoder.feed(frame + b"\x01\x02\x03" + frame) == [RawFrame(PLAIN, None)] * 2
    assert decoder.stats.garbage_bytes == 3


def test_truncated_frame_followed_by_good_one():
    decoder = Protocol1Decoder()
    cut = encode_protocol1((1, 2, 3, 4, 5, 6), 1)[:6]
    assert decoder.feed(cut + encode_protocol1(PLAIN, 2)) == [RawFrame(PLAIN, 2)]
    assert decoder.stats.truncated == 1
    assert decoder.stats.errors == 1


@pytest.mark.parametrize("length", [0, 1, 8, 11, 20])
def test_wrong_payload_length_is_rejected(length):
    decoder = Protocol1Decoder()
    stream = bytes([0xFF]) + bytes(range(1, length + 1)) + bytes([0xFC]) + encode_protocol1(PLAIN)
    assert decoder.feed(stream) == [RawFrame(PLAIN, None)]
    assert decoder.stats.bad_length == 1
    assert decoder.stats.errors == 1


def test_frame_without_end_byte_is_bounded_and_stream_recovers():
    decoder = Protocol1Decoder()
    decoder.feed(b"\xff\x01")
    assert decoder.pending_bytes == 2                   # an unfinished frame waits for its end byte ...
    for _ in range(100):
        assert decoder.feed(b"\x01" * 10) == []
        assert decoder.pending_bytes <= decoder.max_pending_bytes == 21    # ... never past one capped body
    assert decoder.feed(encode_protocol1(PLAIN, 9)) == [RawFrame(PLAIN, 9)]
    assert decoder.pending_bytes == 0
    assert decoder.stats.bad_length == 1
    # Past the longest possible escaped body (20 bytes) the rest is discarded as garbage.
    assert decoder.stats.garbage_bytes == 1 + 100 * 10 - 20


def test_concatenated_frames_with_no_gaps():
    frames = [tuple((i * 37 + k * 911) % 4096 for k in range(6)) for i in range(50)]
    stream = b"".join(encode_protocol1(c, i) for i, c in enumerate(frames))
    decoder = Protocol1Decoder()
    assert decoder.feed(stream) == [RawFrame(c, i) for i, c in enumerate(frames)]
    assert decoder.stats.as_dict() == DecoderStats(frames=50).as_dict()


def test_nine_byte_frame_in_stream_held_at_ten_is_not_misread():
    decoder = Protocol1Decoder()
    stream = encode_protocol1(PLAIN, 0) + encode_protocol1((1, 2, 3, 4, 5, 6)) + encode_protocol1(PLAIN, 1)
    assert decoder.feed(stream) == [RawFrame(PLAIN, 0), RawFrame(PLAIN, 1)]
    assert decoder.variant == 10
    assert decoder.stats.variant_mismatch == 1
    assert decoder.stats.dropped == 0


def test_ten_byte_frame_in_stream_held_at_nine_is_not_misread():
    decoder = Protocol1Decoder()
    stream = encode_protocol1(PLAIN) + encode_protocol1((1, 2, 3, 4, 5, 6), 5) + encode_protocol1(PLAIN)
    assert decoder.feed(stream) == [RawFrame(PLAIN, None)] * 2
    assert decoder.variant == 9
    assert decoder.stats.variant_mismatch == 1


@pytest.mark.parametrize("variant", [9, 10])
def test_forced_variant_rejects_the_other_from_the_first_frame(variant):
    decoder = Protocol1Decoder(variant)
    nine, ten = encode_protocol1(PLAIN), encode_protocol1(PLAIN, 4)
    got = decoder.feed(nine + ten)
    assert got == [RawFrame(PLAIN, None if variant == 9 else 4)]
    assert decoder.variant == variant
    assert decoder.stats.variant_mismatch == 1


def test_variant_is_detected_from_first_well_formed_frame_not_from_errors():
    decoder = Protocol1Decoder()
    decoder.feed(b"\xff\x01\x02\xfc" + b"\xff\xf0\x01" + bytes(9) + b"\xfc")
    assert decoder.variant is None
    decoder.feed(encode_protocol1(PLAIN, 0))
    assert decoder.variant == 10


@pytest.mark.parametrize(
    "counters, dropped",
    [
        ([5, 6, 7], 0),
        ([5, 6, 9], 2),
        ([254, 255, 0, 1], 0),  # wrap-around is continuous
        ([250, 3], 8),  # 251..255 and 0..2 lost across the wrap
        ([10, 10], 255),  # a repeat reads as a full lap lost, mod 256
    ],
)
def test_counter_gaps_count_dropped_frames(counters, dropped):
    decoder = Protocol1Decoder()
    stream = b"".join(encode_protocol1(PLAIN, c) for c in counters)
    # the last frame after a gap waits for a neighbour; at the end of the input nothing contradicts it
    assert [f.counter for f in decoder.feed(stream) + decoder.flush()] == counters
    assert decoder.stats.dropped == dropped


def test_corrupted_frame_between_good_ones_counts_as_one_dropped():
    decoder = Protocol1Decoder()
    bad = encode_protocol1(PLAIN, 1)[:-1]  # loses its end byte: truncated by the next start
    decoder.feed(encode_protocol1(PLAIN, 0) + bad)
    decoder.feed(encode_protocol1(PLAIN, 2) + encode_protocol1(PLAIN, 3))
    assert decoder.stats.truncated == 1
    assert decoder.stats.dropped == 1
    assert decoder.stats.frames == 3


def test_counter_continuity_holds_across_feed_calls():
    decoder = Protocol1Decoder()
    for c in (254, 255, 0, 2, 3):
        decoder.feed(encode_protocol1(PLAIN, c))
    assert decoder.stats.dropped == 1


def _counters(decoder: Protocol1Decoder, counters: list[int]) -> list[int]:
    stream = b"".join(encode_protocol1(PLAIN, c) for c in counters)
    return [f.counter for f in decoder.feed(stream) + decoder.flush()]


@pytest.mark.parametrize("bad", [0, 7, 9, 12, 200, 255])
def test_a_lone_damaged_counter_is_one_bad_frame_not_a_gap(bad):
    """Counter byte 10 damaged to ``bad``: that frame is dropped and counted, time goes on by one slot."""
    decoder = Protocol1Decoder()
    assert _counters(decoder, [7, 8, 9, bad, 11, 12]) == [7, 8, 9, 11, 12]
    assert decoder.stats.bad_counter == 1
    assert decoder.stats.dropped == 1          # the damaged frame's sample is missing, no more
    assert decoder.stats.frames == 5


def test_a_real_gap_keeps_its_length_and_no_frame_is_called_damaged():
    decoder = Protocol1Decoder()
    assert _counters(decoder, [7, 8, 60, 61, 62]) == [7, 8, 60, 61, 62]
    assert decoder.stats.dropped == 51 and decoder.stats.bad_counter == 0


def test_a_damaged_counter_right_after_a_gap_is_still_caught():
    decoder = Protocol1Decoder()
    assert _counters(decoder, [7, 8, 3, 31, 32]) == [7, 8, 31, 32]   # 9..30 lost, then 3 is damaged
    assert decoder.stats.bad_counter == 1
    assert decoder.stats.dropped == 22


def test_a_repeated_counter_followed_by_the_next_is_damage():
    decoder = Protocol1Decoder()
    assert _counters(decoder, [7, 8, 8, 9, 10]) == [7, 8, 9, 10]
    assert decoder.stats.bad_counter == 1 and decoder.stats.dropped == 0


# --- encoder and factory validation ----------------------------------------------------


@pytest.mark.parametrize(
    "counts, counter",
    [((4096, 0, 0, 0, 0, 0), None), ((0, 0, 0, 0, 0, -1), None), (PLAIN, 256), (PLAIN, -1), (PLAIN[:5], None)],
)
def test_encode_protocol1_rejects_out_of_range(counts, counter):
    with pytest.raises(ValueError):
        encode_protocol1(counts, counter)


@pytest.mark.parametrize("values", [(1.0,) * 5, (1.0, 2.0, 3.0, 4.0, 5.0, float("nan"))])
def test_encode_protocol2_rejects_what_no_decoder_could_read(values):
    with pytest.raises(ValueError):
        encode_protocol2(values)


def test_make_decoder():
    assert isinstance(make_decoder(1), Protocol1Decoder)
    assert make_decoder(1, 10).variant == 10
    assert isinstance(make_decoder(2), Protocol2Decoder)
    for args in [(3,), (1, 8), (2, 9)]:
        with pytest.raises(ValueError):
            make_decoder(*args)


def test_errors_sum_excludes_garbage_and_dropped():
    stats = DecoderStats(frames=1, garbage_bytes=100, truncated=2, bad_escape=3, bad_length=4, variant_mismatch=5,
                         bad_text=6, bad_counter=7, out_of_range=8, implausible_jump=9, dropped=50)
    assert stats.errors == 2 + 3 + 4 + 5 + 6 + 7 + 8 + 9
    assert stats.as_dict()["garbage_bytes"] == 100


# --- protocol 2 ------------------------------------------------------------------------


@given(
    st.lists(st.tuples(*[st.floats(-9999, 9999)] * 6), min_size=1, max_size=10),
    st.lists(st.integers(0, 600)),
)
def test_protocol2_round_trip_split_anywhere(frames, cuts):
    stream = b"".join(encode_protocol2(v) for v in frames)
    decoder = Protocol2Decoder()
    got = feed_all(decoder, split_at(stream, cuts))
    assert got == [ValueFrame(tuple(float("%.2f" % x) for x in v)) for v in frames]
    assert decoder.stats.errors == 0


@pytest.mark.parametrize("sep", [" ", ",", ";", "\t", ", ", " ; ", "  \t ", ",\t;"])
def test_protocol2_separators(sep):
    text = sep.join(["0.01", "-0.98", "1.00", "12.50", "-250.25", "0.00"])
    decoder = Protocol2Decoder()
    assert decoder.feed(b"\xff" + text.encode() + b"\r\n\xfc") == [
        ValueFrame((0.01, -0.98, 1.0, 12.5, -250.25, 0.0))
    ]


def test_protocol2_negative_numbers():
    frame = encode_protocol2((-1.5, -0.01, -1.0, -499.99, -0.0, -3.0))
    assert Protocol2Decoder().feed(frame) == [ValueFrame((-1.5, -0.01, -1.0, -499.99, -0.0, -3.0))]


@pytest.mark.parametrize("text", [b"", b"1 2 3 4 5", b"1 2 3 4 5 6 7", b" , ; "])
def test_protocol2_wrong_count(text):
    decoder = Protocol2Decoder()
    good = encode_protocol2((1, 2, 3, 4, 5, 6))
    assert decoder.feed(b"\xff" + text + b"\xfc" + good) == [ValueFrame((1.0, 2.0, 3.0, 4.0, 5.0, 6.0))]
    assert decoder.stats.bad_length == 1
    assert decoder.stats.errors == 1


@pytest.mark.parametrize(
    "text",
    [b"1 2 3 4 5 x", b"1 2 3 4 5 nan", b"1 2 3 4 5 inf", b"1 2 3 4 5 1e3", b"1 2 3 4 5 1-2",
     b"1 2 3 4 5 1.2.3", b"1 2 3 4 5 -", b"1 2 3 4 5 6\x00", b"1 2 3 4 5 \xf0\x0f"],
)
def test_protocol2_garbage_text(text):
    decoder = Protocol2Decoder()
    good = encode_protocol2((1, 2, 3, 4, 5, 6))
    assert decoder.feed(b"\xff" + text + b"\xfc" + good) == [ValueFrame((1.0, 2.0, 3.0, 4.0, 5.0, 6.0))]
    assert decoder.stats.bad_text == 1
    assert decoder.stats.errors == 1


def test_protocol2_truncated_and_unterminated_frames_recover():
    decoder = Protocol2Decoder()
    good = encode_protocol2((1, 2, 3, 4, 5, 6))
    assert decoder.feed(b"garbage" + good[:10] + good) == [ValueFrame((1.0, 2.0, 3.0, 4.0, 5.0, 6.0))]
    assert decoder.stats.garbage_bytes == 7
    assert decoder.stats.truncated == 1
    decoder.feed(b"\xff" + b"1 " * 1000)
    assert decoder.feed(good) == [ValueFrame((1.0, 2.0, 3.0, 4.0, 5.0, 6.0))]
    assert decoder.stats.bad_length == 1


# --- hostile input: both decoders ------------------------------------------------------

HOSTILE = st.lists(
    st.one_of(
        st.binary(max_size=30),
        st.sampled_from([b"\xff", b"\xfc", b"\xf0", b"\xf0\x0f", b" ", b",", b"-", b"1.25"]),
        st.builds(encode_protocol1, COUNTS, st.one_of(st.none(), COUNTER)),
        st.builds(encode_protocol2, st.tuples(*[st.floats(-999, 999)] * 6)),
    ),
    max_size=40,
).map(b"".join)


@pytest.mark.slow(seconds=2)
@settings(max_examples=300)
@given(HOSTILE, st.lists(st.integers(0, 2000)), st.sampled_from([1, 2]), st.sampled_from([None, 9, 10]))
def test_feed_never_raises_and_stats_add_up(stream, cuts, protocol, variant):
    if protocol == 2:
        variant = None
    whole, pieces = make_decoder(protocol, variant), make_decoder(protocol, variant)
    # the final start byte settles any open frame; flush gives a frame held for its neighbour
    got = whole.feed(stream) + whole.feed(b"\xff") + whole.flush()
    assert len(got) == whole.stats.frames
    # Every start byte but the last opened exactly one attempt: a frame or one error.
    assert whole.stats.frames + whole.stats.errors == (stream + b"\xff").count(START) - 1
    assert 0 <= whole.stats.garbage_bytes <= len(stream)
    # The outcome does not depend on how the serial reads cut the stream.
    assert feed_all(pieces, split_at(stream, cuts) + [b"\xff"]) + pieces.flush() == got
    assert pieces.stats == whole.stats
    if protocol == 1:
        assert pieces.variant == whole.variant
        assert all(0 <= x <= 4095 for f in got for x in f.counts)
        assert variant is None or all((f.counter is None) == (variant == 9) for f in got)


def test_a_variant_detected_from_a_damaged_first_frame_is_corrected():
    """A byte lost from the first 10-byte frame must not lock the decoder on 9 forever."""
    damaged = encode_protocol1([100, 200, 300, 400, 500, 600], 0)
    damaged = damaged[:3] + damaged[4:]          # one payload byte lost: 9 bytes, looks like the other variant
    good = [encode_protocol1([1000 + k, 2, 3, 4, 5, 6], k) for k in range(1, 40)]
    dec = Protocol1Decoder()
    frames = dec.feed(damaged + b"".join(good))
    assert dec.variant == 10
    # the damaged frame itself cannot be told from a 9-byte one; the RELOCK_AFTER - 1 frames it
    # took to see the mistake are counted and lost; from then on every frame decodes
    assert frames[0].counter is None
    assert [f.counts[0] for f in frames[1:]] == [1000 + k for k in range(Protocol1Decoder.RELOCK_AFTER, 40)]
    assert dec.stats.variant_mismatch == Protocol1Decoder.RELOCK_AFTER - 1


def test_a_forced_variant_is_never_relocked():
    dec = Protocol1Decoder(variant=9)
    frames = dec.feed(b"".join(encode_protocol1([1, 2, 3, 4, 5, 6], k) for k in range(20)))
    assert frames == [] and dec.variant == 9 and dec.stats.variant_mismatch == 20
