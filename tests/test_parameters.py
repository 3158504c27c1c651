"""The parameter table over a pipeline: names, limits, live effect, and the overrides file."""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink

from fusion.boards import load_board
from fusion.estimators import ESTIMATORS
from gateway.config import load_config
from gateway.errors import UserError
from gateway.mavlink.param_wire import from_wire, to_wire
from gateway.mavlink.service import build_service
from gateway.pipeline import build_pipeline


def table(tmp_path, estimator: str = "angular-kalman", params_file: str = "params.yaml"):
    cfg = load_config(None, {"estimator": estimator})
    pipeline = build_pipeline(cfg, load_board("ts2").calibration("4g"), [])
    return pipeline, build_service(pipeline, [], str(tmp_path / params_file)).params


@pytest.mark.parametrize("estimator", list(ESTIMATORS))
def test_every_estimator_gives_short_unique_names_with_units(tmp_path, estimator):
    _, store = table(tmp_path, estimator)
    names = [p.name for p in store.params]
    assert len(names) == len(set(names)) and all(len(n) <= 16 for n in names)
    for p in store.params:
        if p.name.startswith("EST_"):
            assert p.unit and p.doc, p.name
            assert p.minimum < p.get() < p.maximum or p.minimum <= p.get() <= p.maximum


def test_every_published_message_has_its_documented_rate_parameter(tmp_path):
    _, store = table(tmp_path)
    assert [p.name for p in store.params if p.name.startswith("SR_")] == [
        "SR_HEARTBEAT", "SR_SYS_STATUS", "SR_SYSTEM_TIME", "SR_ATTITUDE", "SR_ATT_QUAT", "SR_RAW_IMU",
        "SR_SCALED_IMU", "SR_HIGHRES_IMU", "SR_VIBRATION"]          # README's names, one per message sent


def test_estimator_parameters_retune_the_running_estimator(tmp_path):
    pipeline, store = table(tmp_path)
    assert store.set("EST_R_ANG", 300.0) is None
    assert pipeline.steering().estimator.settings.r_angle_deg2 == 300.0


def test_calibration_parameters_replace_the_pipelines_calibration(tmp_path):
    pipeline, store = table(tmp_path)
    before = pipeline.steering().calibration.apply([2048] * 6)
    assert store.set("CAL_AX_BIAS", 1.70) is None
    after = pipeline.steering().calibration.apply([2048] * 6)
    assert after[0] == pytest.approx(3.28 * (2048 * 3.3 / 4096 - 1.70))
    assert after[1:] == before[1:]
    assert store.set("MNT_AXES", 213) is None          # swap x and y
    swapped = pipeline.steering().calibration.apply([2048] * 6)
    assert swapped[0] == pytest.approx(after[1]) and swapped[3] == pytest.approx(after[4])


@pytest.mark.parametrize("wire_type, wire_value", [
    (mavlink.MAV_PARAM_TYPE_REAL32, 213.0),                                        # MAVProxy, MAVSDK now
    (mavlink.MAV_PARAM_TYPE_INT32, struct.unpack("<f", struct.pack("<i", 213))[0]),  # byte-wise (MAVSDK, QGC)
    (mavlink.MAV_PARAM_TYPE_INT32, 213.0),                                         # C-cast (pymavlink)
])
def test_an_integer_is_taken_in_every_form_a_client_sends_and_goes_out_as_real32(tmp_path, wire_type, wire_value):
    _, store = table(tmp_path)
    _, param = store.find("MNT_AXES")
    assert from_wire(param, wire_type, wire_value) == 213.0
    assert to_wire(213.0) == (213.0, mavlink.MAV_PARAM_TYPE_REAL32)
    _, real = store.find("CAL_AX_BIAS")
    assert from_wire(real, mavlink.MAV_PARAM_TYPE_INT32, 1.0) == "a REAL32 parameter takes REAL32"


@pytest.mark.parametrize("name, value, reason", [
    ("CAL_AX_BIAS", 4.0, "out of range"), ("CAL_AX_K", 0.0, "must not be zero"),
    ("CAL_ACC_RANGE_G", 2.0, "read-only"), ("MNT_AXES", 124, "is not one of"), ("MNT_SIGNS", 2.5, "whole number"),
    ("SR_ATTITUDE", -1.0, "out of range"), ("NO_SUCH", 1.0, "no parameter"),
])
def test_refusals_say_why_and_change_nothing(tmp_path, name, value, reason):
    _, store = table(tmp_path)
    before = {p.name: p.get() for p in store.params}
    assert reason in store.set(name, value)
    assert {p.name: p.get() for p in store.params} == before
    assert not (tmp_path / "params.yaml").exists()


def test_only_what_was_set_persists_and_applies_on_the_next_start(tmp_path):
    _, store = table(tmp_path)
    store.set("CAL_WX_BIAS", 1.55)
    store.set("SR_ATTITUDE", 25.0)
    store.flush()                    # saved soon after a change; at once when asked
    saved = yaml.safe_load((tmp_path / "params.yaml").read_text())
    assert saved == {"calibration": {"config/ts2.yaml": {"CAL_WX_BIAS": 1.55}, "config/ts2.yaml 4g": {}},
                     "settings": {"SR_ATTITUDE": 25.0}}
    assert [p.name for p in (tmp_path).iterdir() if p.name.startswith(".")] == []   # no temp file left
    _, again = table(tmp_path)
    assert again.find("CAL_WX_BIAS")[1].get() == 1.55
    assert again.find("SR_ATTITUDE")[1].get() == 25.0


def test_a_malformed_overrides_file_is_a_clear_error(tmp_path):
    (tmp_path / "params.yaml").write_text("settings: [1,\n")
    with pytest.raises(UserError, match="parameters file .*params.yaml line 2: not valid YAML"):
        table(tmp_path)


def test_overrides_of_the_shipped_board_do_not_shadow_a_board_made_from_it(tmp_path):
    _, store = table(tmp_path)
    store.set("CAL_AX_BIAS", 1.5)
    store.flush()
    mine = tmp_path / "mine.yaml"
    mine.write_text((Path(__file__).parents[1] / "config" / "ts2.yaml").read_text())
    cfg = load_config(None, {"estimator": "angular-kalman"})
    pipeline = build_pipeline(cfg, load_board(str(mine)).calibration("4g"), [])
    again = build_service(pipeline, [], str(tmp_path / "params.yaml")).params
    assert again.find("CAL_AX_BIAS")[1].get() == 1.83


def test_a_gyro_override_holds_at_every_accelerometer_range(tmp_path):
    _, store = table(tmp_path)
    store.set("CAL_WY_BIAS", 1.55)
    store.flush()
    cfg = load_config(None, {"estimator": "angular-kalman"})
    pipeline = build_pipeline(cfg, load_board("ts2").calibration("6g"), [])
    again = build_service(pipeline, [], str(tmp_path / "params.yaml")).params
    assert again.find("CAL_WY_BIAS")[1].get() == 1.55
    assert again.find("CAL_AX_BIAS")[1].get() == 1.82          # the 6 g table's own value


def test_a_burst_of_changes_is_saved_in_few_writes_and_completely(tmp_path, monkeypatch):
    import time

    from gateway.mavlink import param_file

    _, store = table(tmp_path)
    writes = []
    real_write = param_file.OverridesFile.write

    def counted(self, mine):
        writes.append(time.monotonic())
        real_write(self, mine)

    monkeypatch.setattr(param_file.OverridesFile, "write", counted)
    for i in range(200):                                    # 200 changes in about 0.4 s
        assert store.set("SR_RAW_IMU", float(1 + i % 50)) is None
        time.sleep(0.002)
    store.set("SR_RAW_IMU", 42.0)
    # due 0.3 s after the last change; the bound is loose because fsync on a busy disk can take seconds
    deadline = time.monotonic() + 10
    path = tmp_path / "params.yaml"
    while time.monotonic() < deadline:
        if path.exists() and (yaml.safe_load(path.read_text()) or {}).get("settings", {}).get("SR_RAW_IMU") == 42:
            break
        time.sleep(0.05)
    else:
        raise AssertionError("the last value never reached the file")
    assert 1 <= len(writes) <= 3


def test_temporary_files_a_killed_gateway_left_are_removed_at_start(tmp_path):
    import os
    import time

    stale, fresh = tmp_path / ".params.yaml.abc123.tmp", tmp_path / ".params.yaml.def456.tmp"
    for path in (stale, fresh):
        path.write_text("half a file")
    old = time.time() - 3600
    os.utime(stale, (old, old))
    table(tmp_path)
    assert not stale.exists()
    assert fresh.exists()          # may be another gateway's write in progress


def test_every_estimator_setting_declares_its_est_name_once():
    """The EST_ names come from one place, each estimator's settings: none is made up by the gateway."""
    from fusion.estimators import ESTIMATORS, make_estimator
    from gateway.mavlink.estimator_params import estimator_params

    for name in ESTIMATORS:
        estimator = make_estimator(name)
        fields = dataclasses.fields(estimator.settings)
        declared = [f.metadata["param"] for f in fields]
        assert all(p.startswith("EST_") and len(p) <= 16 for p in declared), (name, declared)
        assert len(set(declared)) == len(declared), (name, declared)
        assert [p.name for p in estimator_params(estimator)] == declared
