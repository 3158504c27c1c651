"""Every file the gateway and its tools read, given any bytes: it loads, or one line of the project's own error.

The config and board files have theirs beside their other tests (test_config, test_calibration).
"""

from __future__ import annotations

import struct
import zlib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fusion.recordings import read_blackbird, read_broad, read_reference_csv
from fusion.validation import InputError
from gateway.files import EXTENSIONS, open_recording
from gateway.files.capture import MAGIC

ANY_BYTES = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def reads_or_refuses(read, path, data: bytes) -> None:
    """``read(path)`` of a file holding ``data`` returns, or raises one line of InputError naming the file."""
    path.write_bytes(data)
    try:
        read(path)
    except InputError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)


def read_recording(path) -> None:
    recording = open_recording(str(path))
    if recording.format == "tlog":
        list(recording.packets())
    else:
        recording.read()


def numbers_text(alphabet: str = "0123456789.-e, \n#%\t\x00\xe9") -> st.SearchStrategy[bytes]:
    return st.text(st.sampled_from(alphabet), max_size=400).map(lambda t: t.encode("utf-8"))


@ANY_BYTES
@given(suffix=st.sampled_from(sorted(EXTENSIONS) + [""]), data=st.one_of(st.binary(max_size=600), numbers_text()))
def test_any_bytes_read_as_a_recording_or_raise_the_projects_error(tmp_path, suffix, data):
    reads_or_refuses(read_recording, tmp_path / f"any{suffix}", data)


def capture_bytes(header: bytes, chunks: list[tuple[float, bytes]]) -> bytes:
    body = b"".join(struct.pack("<dII", t, len(p), zlib.crc32(p)) + p for t, p in chunks)
    return MAGIC + struct.pack("<I", len(header)) + header + body


@ANY_BYTES
@given(header=st.one_of(st.binary(max_size=80),
                        st.dictionaries(st.sampled_from(["format_version", "protocol", "rate_hz", "frame_variant",
                                                         "board", "accel_range", "x"]),
                                        st.one_of(st.integers(-5, 1000), st.text(max_size=5), st.none(),
                                                  st.floats(allow_nan=True)), max_size=7)
                        .map(lambda d: __import__("json").dumps(d).encode())),
       chunks=st.lists(st.tuples(st.floats(0, 10), st.binary(max_size=40)), max_size=4))
def test_any_capture_header_reads_or_raises_the_projects_error(tmp_path, header, chunks):
    reads_or_refuses(read_recording, tmp_path / "any.imucap", capture_bytes(header, chunks))


@ANY_BYTES
@given(data=st.one_of(st.binary(max_size=400),
                      numbers_text("0123456789.-e,\n t_sax_gwydpsqroll").map(
                          lambda b: b"t_s,ax_g,ay_g,az_g,wx_dps,wy_dps,wz_dps,qw,qx,qy,qz\n" + b)))
def test_any_bytes_read_as_a_reference_csv_or_raise_the_projects_error(tmp_path, data):
    reads_or_refuses(read_reference_csv, tmp_path / "any.csv", data)


@ANY_BYTES
@given(data=st.one_of(st.binary(max_size=400),
                      numbers_text("0123456789.-e,\n").map(
                          lambda b: b"t_s,acc_x_mps2,acc_y_mps2,acc_z_mps2,gyr_x_rps,gyr_y_rps,gyr_z_rps,"
                                    b"q_w,q_x,q_y,q_z\n" + b)))
def test_any_bytes_read_as_a_blackbird_flight_or_raise_the_projects_error(tmp_path, data):
    reads_or_refuses(read_blackbird, tmp_path / "any.csv", data)


@ANY_BYTES
@given(data=st.one_of(st.binary(max_size=400), st.binary(max_size=300).map(lambda b: b"MATLAB 5.0 MAT-file".ljust(116)
                                                                             + bytes(8) + b"\x00\x01IM" + b)))
def test_any_bytes_read_as_a_broad_trial_or_raise_the_projects_error(tmp_path, data):
    reads_or_refuses(read_broad, tmp_path / "any.mat", data)


def test_a_latin1_reference_csv_names_the_line(tmp_path):
    path = tmp_path / "ref.csv"
    path.write_bytes("t_s,ax_g\n# Calibración\n".encode("latin-1"))
    with pytest.raises(InputError, match=f"{path} line 2: byte 0xf3 where UTF-8 text was expected"):
        read_reference_csv(path)


def test_a_non_ascii_byte_in_a_text_recording_names_its_line(tmp_path):
    path = tmp_path / "flight.txt"
    path.write_bytes(b"1 2 3 4 5 6 0.0 0\n1 2 3 4 5 6 0.1 0 \xb5\n")
    with pytest.raises(InputError, match=f"{path}: line 2: byte 0xb5 where a text recording has ASCII numbers"):
        open_recording(str(path)).read()


@pytest.mark.parametrize("text, message", [
    ("settings: {EST_X: 1}\nsetings: {}\n", r"unknown key 'setings' \(did you mean settings\?\)"),
    ("settings: {}\nsettings: {}\n", "line 2: key 'settings' given twice"),
    ("calibration: {ts2: [1, 2]}\n", "calibration: expected a mapping of parameters per board"),
])
def test_a_parameters_file_with_a_typo_a_duplicate_or_a_wrong_type_is_refused(tmp_path, text, message):
    from gateway.mavlink.param_file import read_overrides
    path = tmp_path / "params.yaml"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        read_overrides(path)


@ANY_BYTES
@given(data=st.binary(max_size=300))
def test_any_bytes_read_as_a_parameters_file_or_raise_the_projects_error(tmp_path, data):
    from gateway.mavlink.param_file import read_overrides
    reads_or_refuses(read_overrides, tmp_path / "params.yaml", data)


@ANY_BYTES
@given(data=st.one_of(st.binary(max_size=80), st.binary(min_size=32, max_size=32),
                      st.text("0123456789abcdefABCDEFxyz \n", min_size=60, max_size=70).map(str.encode)))
def test_any_bytes_read_as_a_signing_key_or_raise_the_projects_error(tmp_path, data):
    from gateway.mavlink.service import load_signing_key

    def read(path):
        path.chmod(0o600)
        assert len(load_signing_key(str(path))) == 32

    reads_or_refuses(read, tmp_path / "mavlink.key", data)
