"""Encoding and decoding of the IMU's two serial wire protocols (docs/wire-protocols.md).

Protocol 1 carries raw 12-bit ADC counts packed three bytes per channel pair,
framed by ``0xFF`` ... ``0xFC`` with ``0xF0`` escapes, with or without a frame
counter right after the start byte. Protocol 2 carries the six calibrated
values as ASCII text between the same start and end bytes.

The decoders are incremental and never raise on the bytes they are fed: serial
links drop and corrupt bytes, and there is no checksum, so every integrity
signal the protocol offers (framing, escape validity, payload length, counter
continuity) is counted in :class:`DecoderStats` and the decoder resynchronises
on the next start byte. Whether a frame's values are ones the board can send
needs the board's ranges, so that check is a later stage
(:mod:`gateway.screen`), which counts its rejections here too. They work on whole chunks with ``bytes.split`` and
``bytes.find`` rather than byte by byte, because a replay holds millions of
frames.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import NamedTuple, Sequence

START, END, ESCAPE = 0xFF, 0xFC, 0xF0

_START_B = b"\xff"
_END_B = b"\xfc"
_ESC_B = b"\xf0"

# Escaped protocol-1 body: counter + 9 payload bytes, each possibly doubled.
_P1_MAX_BODY = 2 * 10
# Protocol-2 body cap: six "%.2f" values fit many times over; bounds the buffer.
_P2_MAX_BODY = 256

# Protocol 2: the separators accepted, all mapped to a space before splitting.
_P2_SEPARATORS = bytes.maketrans(b",;\t\r\n", b"     ")
# Protocol 2: what may remain of a payload once separators are spaces.
_P2_TEXT = b"0123456789.+- "
# A recording (a replay, a file: source) whose accepted frames make up less than this share of its
# bytes is not a recording of this IMU: random bytes decode a frame now and then (about one in
# 33 kB), never this share (docs/recordings.md).
MIN_FRAME_SHARE = 0.5
NO_FRAMES_HINT = "no IMU frames: wrong baud rate, protocol or device?"


class RawFrame(NamedTuple):
    """One protocol-1 sample: six ADC counts and the frame counter if sent."""

    counts: tuple[int, int, int, int, int, int]
    counter: int | None


class ValueFrame(NamedTuple):
    """One protocol-2 sample: ax ay az (g), wx wy wz (deg/s), calibrated on board."""

    values: tuple[float, float, float, float, float, float]


def _escape(data: bytes) -> bytes:
    """Escape special bytes; ESCAPE goes first so inserted escapes are not re-escaped."""
    return (
        data.replace(_ESC_B, b"\xf0\x00")
        .replace(_START_B, b"\xf0\x0f")
        .replace(_END_B, b"\xf0\x0c")
    )


def _unescape(body: bytes) -> bytes | None:
    """Undo escapes in a frame body, or None if any escape is invalid.

    The three valid pairs start with ESCAPE and end with a non-ESCAPE byte, so
    they never overlap: the body is valid exactly when their counts add up to
    the count of ESCAPE bytes. Replacing ``F0 00`` last keeps the ESCAPE it
    produces from being read again.
    """
    if body.count(_ESC_B) != (
        body.count(b"\xf0\x0f") + body.count(b"\xf0\x0c") + body.count(b"\xf0\x00")
    ):
        return None
    return (
        body.replace(b"\xf0\x0f", _START_B)
        .replace(b"\xf0\x0c", _END_B)
        .replace(b"\xf0\x00", _ESC_B)
    )


def encode_protocol1(counts: Sequence[int], counter: int | None = None) -> bytes:
    """Build a protocol-1 frame as the firmware does (A.5/A.6); for tests and simulators."""
    if len(counts) != 6:
        raise ValueError(f"protocol 1 carries 6 counts, got {len(counts)}")
    for c in counts:
        if not 0 <= c <= 4095:
            raise ValueError(f"ADC count {c} outside 0..4095")
    payload = bytearray()
    if counter is not None:
        if not 0 <= counter <= 255:
            raise ValueError(f"frame counter {counter} outside 0..255")
        payload.append(counter)
    for i in (0, 2, 4):
        a, b = counts[i], counts[i + 1]
        payload += bytes((a & 0xFF, b & 0xFF, ((a >> 4) & 0xF0) | ((b >> 8) & 0x0F)))
    return _START_B + _escape(bytes(payload)) + _END_B


def encode_protocol2(values: Sequence[float]) -> bytes:
    """Build a protocol-2 frame; non-finite values raise since no decoder could read them back."""
    if len(values) != 6:
        raise ValueError(f"protocol 2 carries 6 values, got {len(values)}")
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"value {v} is not finite")
    return _START_B + b" ".join(b"%.2f" % v for v in values) + _END_B


@dataclass
class DecoderStats:
    """Counters of what a decoder saw; the link-quality figures the gateway reports."""

    frames: int = 0
    garbage_bytes: int = 0
    truncated: int = 0
    bad_escape: int = 0
    bad_length: int = 0
    variant_mismatch: int = 0
    bad_text: int = 0
    # a lone frame counter that disagrees with the frames on both sides of it
    bad_counter: int = 0
    # values the board cannot send (gateway.screen): out of its range, or a jump no sensor makes in 2 ms
    out_of_range: int = 0
    implausible_jump: int = 0
    # frames missing from the sample stream by the counters: lost on the link or rejected as damaged
    dropped: int = 0

    @property
    def errors(self) -> int:
        """Rejected frame attempts; garbage is counted in bytes and drops are not decoder errors."""
        return (
            self.truncated
            + self.bad_escape
            + self.bad_length
            + self.variant_mismatch
            + self.bad_text
            + self.bad_counter
            + self.out_of_range
            + self.implausible_jump
        )

    def as_dict(self) -> dict[str, int]:
        """The counters by field name, for logs and status messages."""
        return asdict(self)

    def summary(self, span_s: float) -> str:
        """One line a user reads at the end of a replay and in the live log (``span_s``: the sample clock's)."""
        kinds = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in self.as_dict().items()
                          if v and k not in ("frames", "dropped", "garbage_bytes"))
        errors = f"{self.errors} decoder errors" + (f" ({kinds})" if kinds else "")
        garbage = f", {self.garbage_bytes} garbage bytes" if self.garbage_bytes else ""
        return f"{self.frames} frames, {errors}, {self.dropped} dropped{garbage}, span {span_s:.2f} s"


class _Deframer:
    """Splits a byte stream into frame bodies and counts framing errors.

    A frame attempt starts at a start byte and ends at the first end byte
    within ``_max_body`` bytes. A start byte before that is a truncation; no
    end byte within the cap is a length error, and the bytes past the cap are
    garbage. Everything is decided from the first ``_max_body + 1`` bytes after
    the start byte, so the outcome does not depend on how the stream is cut
    into ``feed()`` calls, and at most one capped frame is ever buffered.
    """

    _max_body: int
    # A body cut by a start byte right after an escape is a bad escape (protocol 1).
    _escapes: bool

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._buf = b""  # an unfinished frame from its start byte; empty while hunting
        self.bytes_in = 0       # every byte fed
        self.frame_bytes = 0    # the bytes of the frames accepted, start and end bytes included

    @property
    def frame_share(self) -> float:
        """The share of the bytes fed that were accepted frames (1.0 before any byte)."""
        return self.frame_bytes / self.bytes_in if self.bytes_in else 1.0

    @property
    def pending_bytes(self) -> int:
        """Bytes of an unfinished frame held for the next ``feed`` (at most ``max_pending_bytes``)."""
        return len(self._buf)

    @property
    def max_pending_bytes(self) -> int:
        """The most bytes ever held: one capped frame body and its start byte."""
        return self._max_body + 1

    def _bodies(self, data: bytes) -> list[bytes]:
        self.bytes_in += len(data)
        buf = self._buf + data if self._buf else bytes(data)
        parts = buf.split(_START_B)
        stats = self.stats
        garbage = len(parts[0])
        bodies: list[bytes] = []
        if len(parts) > 1:
            maxb = self._max_body
            truncated = bad_escape = bad_length = 0
            last = parts.pop()
            for chunk in parts[1:]:
                e = chunk.find(END, 0, maxb + 1)
                if e >= 0:
                    bodies.append(chunk[:e])
                    garbage += len(chunk) - e - 1
                elif len(chunk) > maxb:
                    bad_length += 1
                    garbage += len(chunk) - maxb
                elif self._escapes and chunk.endswith(_ESC_B):
                    bad_escape += 1
                else:
                    truncated += 1
            e = last.find(END, 0, maxb + 1)
            if e >= 0:
                bodies.append(last[:e])
                garbage += len(last) - e - 1
                self._buf = b""
            elif len(last) > maxb:
                bad_length += 1
                garbage += len(last) - maxb
                self._buf = b""
            else:
                self._buf = _START_B + last
            stats.truncated += truncated
            stats.bad_escape += bad_escape
            stats.bad_length += bad_length
        else:
            self._buf = b""
        stats.garbage_bytes += garbage
        return bodies

    def flush(self) -> list:
        """Frames held back for a look at the next one, at the end of the input (none by default)."""
        return []


class Protocol1Decoder(_Deframer):
    """Incremental protocol-1 decoder (raw ADC counts).

    ``variant`` is the unescaped payload length: 10 with a frame counter, 9
    without. Left as None it is taken from the first well-formed frame and then
    held, so a stray frame of the other length is counted, never misread. A
    detected variant that the next ``RELOCK_AFTER`` frames in a row all
    contradict was detected from a damaged frame: the decoder takes the
    other one (a forced variant is never changed).

    Frame counters: a frame whose counter follows the last one goes out at
    once. One that does not (frames lost, or its counter byte damaged) is held
    until the next frame says which: if the next continues it, the frames
    between were lost and the gap is kept (``dropped``); if the next follows
    the last good counter by one or two (a repeated counter, a counter that
    jumped and came back), or continues neither, the held counter disagrees
    with its neighbours and was damaged: the frame is
    dropped and counted as ``bad_counter`` (the byte that broke its counter
    may have broken its values too, and one sample of 510 is not missed), and
    the next frame is judged against the last good counter. One bad byte
    costs one sample, not 255 frames of time; two damaged counters in a row
    cost two samples. Only frames after a discontinuity wait, by one frame
    (~2 ms).
    """

    RELOCK_AFTER = 8

    _max_body = _P1_MAX_BODY
    _escapes = True

    def __init__(self, variant: int | None = None) -> None:
        if variant not in (None, 9, 10):
            raise ValueError(f"protocol 1 variant must be 9, 10 or None, got {variant!r}")
        super().__init__()
        self.variant: int | None = variant
        self._detect = variant is None
        self._contradicted = 0   # frames in a row of the other variant
        self._prev_counter: int | None = None
        self._held: RawFrame | None = None   # a frame whose counter broke the sequence, awaiting the next

    def flush(self) -> list[RawFrame]:
        """The held frame at the end of the input: nothing after it disagrees, so its gap stands."""
        held, self._held = self._held, None
        if held is None:
            return []
        assert held.counter is not None and self._prev_counter is not None
        self.stats.dropped += (held.counter - self._prev_counter - 1) & 0xFF
        self._prev_counter = held.counter
        self.stats.frames += 1
        self.frame_bytes += (self.variant or 9) + 2
        return [held]

    def feed(self, data: bytes) -> list[RawFrame]:
        """Decode what ``data`` completes; partial frames wait for the next call."""
        out: list[RawFrame] = []
        append = out.append
        variant = self.variant
        prev = self._prev_counter
        held = self._held
        bad_escape = bad_length = mismatch = dropped = bad_counter = 0
        for body in self._bodies(data):
            if ESCAPE in body:
                unescaped = _unescape(body)
                if unescaped is None:
                    bad_escape += 1
                    continue
                body = unescaped
            n = len(body)
            if n != variant:
                if n != 9 and n != 10:
                    bad_length += 1
                    continue
                if variant is not None:
                    self._contradicted += 1
                    if not self._detect or self._contradicted < self.RELOCK_AFTER:
                        mismatch += 1
                        continue
                variant = n
            self._contradicted = 0
            if n == 10:
                counter, x0, y0, m0, x1, y1, m1, x2, y2, m2 = body
            else:
                counter = None
                x0, y0, m0, x1, y1, m1, x2, y2, m2 = body
            frame = RawFrame((
                x0 | ((m0 & 0xF0) << 4), y0 | ((m0 & 0x0F) << 8),
                x1 | ((m1 & 0xF0) << 4), y1 | ((m1 & 0x0F) << 8),
                x2 | ((m2 & 0xF0) << 4), y2 | ((m2 & 0x0F) << 8),
            ), counter)
            if counter is None or prev is None:
                append(frame)
                prev = counter
                continue
            ahead = (counter - prev) & 0xFF or 256     # frames on from the last good counter
            if held is not None:
                held_counter: int = held.counter   # type: ignore[assignment]   # only counted frames are held
                if ahead > 2 and (counter - held_counter) & 0xFF == 1:   # it continues the held one: a gap
                    dropped += ((held_counter - prev) & 0xFF or 256) - 1
                    append(held)
                    prev, ahead = held_counter, 1
                else:   # it follows the last good one, or disagrees with the held one: that one is damaged
                    bad_counter += 1
                    if ahead <= 2:
                        dropped += ahead - 1
                        append(frame)
                        prev, held = counter, None
                        continue
                held = None
            if ahead == 1:
                append(frame)
                prev = counter
            else:
                held = frame
        self.variant = variant
        self._prev_counter = prev
        self._held = held
        # escapes are rare in real payloads: their extra bytes go uncounted
        self.frame_bytes += len(out) * ((variant or 9) + 2)
        stats = self.stats
        stats.frames += len(out)
        stats.bad_escape += bad_escape
        stats.bad_length += bad_length
        stats.variant_mismatch += mismatch
        stats.dropped += dropped
        stats.bad_counter += bad_counter
        return out


class Protocol2Decoder(_Deframer):
    """Incremental protocol-2 decoder (six calibrated values as ASCII text).

    The report leaves the separator open, so any run of spaces, commas,
    semicolons, tabs, CR or LF separates values. Only plain decimal numbers are
    accepted (no exponents, nan or inf), since the board prints ``%.2f``.
    """

    _max_body = _P2_MAX_BODY
    _escapes = False

    def feed(self, data: bytes) -> list[ValueFrame]:
        """Decode what ``data`` completes; partial frames wait for the next call."""
        out: list[ValueFrame] = []
        bad_text = bad_length = 0
        for body in self._bodies(data):
            text = body.translate(_P2_SEPARATORS)
            if text.translate(None, _P2_TEXT):
                bad_text += 1
                continue
            try:
                values = tuple(map(float, text.split()))
            except ValueError:
                bad_text += 1
                continue
            if len(values) != 6:
                bad_length += 1
                continue
            self.frame_bytes += len(body) + 2
            out.append(ValueFrame(values))
        stats = self.stats
        stats.frames += len(out)
        stats.bad_text += bad_text
        stats.bad_length += bad_length
        return out


def make_decoder(protocol: int, variant: int | None = None) -> Protocol1Decoder | Protocol2Decoder:
    """Decoder for a configured protocol; a variant only makes sense for protocol 1."""
    if protocol == 1:
        return Protocol1Decoder(variant)
    if protocol == 2:
        if variant is not None:
            raise ValueError("protocol 2 has no variants")
        return Protocol2Decoder()
    raise ValueError(f"unknown protocol {protocol!r}, expected 1 or 2")


def not_frames(decoder: Protocol1Decoder | Protocol2Decoder) -> str | None:
    """Why a file that was read to its end is not a recording of this IMU, or None if it is one.

    No frames at all, or frames that make up less than ``MIN_FRAME_SHARE`` of its bytes: random bytes
    decode one now and then (docs/recordings.md).
    """
    if decoder.stats.frames == 0:
        return f"{NO_FRAMES_HINT} ({decoder.stats.garbage_bytes} bytes of garbage)"
    if decoder.frame_share < MIN_FRAME_SHARE:
        return (f"{NO_FRAMES_HINT} (only {100 * decoder.frame_share:.1f} % of its {decoder.bytes_in} bytes are frames: "
                f"{decoder.stats.frames} frames; a recording is at least {100 * MIN_FRAME_SHARE:.0f} % frames)")
    return None
