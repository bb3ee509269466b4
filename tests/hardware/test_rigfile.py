"""The rig file: the examples pass `rehab rig check`, bad files are refused in words naming
the field and its line."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.cli import main
from controller.hardware.rigfile import (
    EXAMPLES,
    RigFileError,
    TwoLinkDynamics,
    XYDynamics,
    load_rig_file,
    parse_rig_file,
)

TWO_LINK = (EXAMPLES / "two-link.toml").read_text()


@pytest.mark.parametrize("name", ["two-link.toml", "xy-gantry.toml"])
def test_examples_pass_rig_check(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["rig", "check", str(EXAMPLES / name)]) == 0
    out = capsys.readouterr().out
    assert "RPDO1" in out and "0x6071 target torque" in out
    assert "0x6060:00 = 10" in out  # cyclic synchronous torque
    assert "EDS PROBLEM" not in out


def test_dynamics_follow_the_kinematics() -> None:
    assert isinstance(load_rig_file(EXAMPLES / "two-link.toml").dynamics, TwoLinkDynamics)
    xy = load_rig_file(EXAMPLES / "xy-gantry.toml")
    assert isinstance(xy.dynamics, XYDynamics)
    assert xy.axes[1].direction == -1


def _line_of(text: str, needle: str) -> int:
    return next(n for n, line in enumerate(text.splitlines(), 1) if needle in line)


@pytest.mark.parametrize(
    ("old", "new", "field", "anchor", "words"),
    [
        (
            "gear_ratio = 50.0            # motor",
            "gear_ratio = -5.0 # motor",
            "axes[0].gear_ratio",
            "gear_ratio = -5",
            "greater than 0",
        ),
        (
            "rated_current = 6.0",
            "rated_current = 0.0",
            "axes[1].rated_current",
            "rated_current = 0.0",
            "greater than 0",
        ),
        ("m1 = 3.0", "m1 = -3.0", "dynamics.m1", "m1 = -3.0", "greater than 0"),
        (
            'address = "192.168.1.1"\n',
            "",
            "force_sensor.address",
            "[force_sensor]",
            "required but missing",
        ),
        (
            "stale_ticks = 2",
            "stale_tick = 2",
            "force_sensor.stale_tick",
            "stale_tick = 2",
            "not a rig file field",
        ),
        ("consumer_ms = 50", "consumer_ms = 12", "can", "[can]", "at least twice heartbeat_ms"),
        ("bitrate = 1000000", "bitrate = 12", "can.bitrate", "bitrate = 12", "1000000"),
        ("node_id = 2", "node_id = 1", "axes", "[[axes]]", "must all differ"),
        ("home = 1.9", "home = 2.9", "axes", "[[axes]]", "outside its limits"),
        (
            "limits = [0.1, 2.8]",
            "limits = [2.8, 0.1]",
            "axes[1].limits",
            "limits = [2.8, 0.1]",
            "lower < upper",
        ),
        (
            'frame = "link2"',
            'frame = "link3"',
            "force_sensor.mounting.frame",
            'frame = "link3"',
            "'link2' or 'base'",
        ),
        (
            "stop_category = 1",
            "stop_category = 4",
            "safety.stop_category",
            "stop_category = 4",
            "0, 1 or 2",
        ),
        (
            'kinematics = "two-link"',
            'kinematics = "scara"',
            "kinematics",
            "kinematics =",
            "'two-link' or 'xy'",
        ),
    ],
)
def test_bad_file_names_field_and_line(
    old: str, new: str, field: str, anchor: str, words: str
) -> None:
    assert old in TWO_LINK
    text = TWO_LINK.replace(old, new, 1)
    with pytest.raises(RigFileError) as err:
        parse_rig_file(text, source="bad.toml", base_dir=EXAMPLES)
    message = str(err.value)
    assert f"({field})" in message, message
    assert words in message, message
    assert f"line {_line_of(text, anchor)} " in message, message


def test_rig_check_refuses_with_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "rig.toml"
    bad.write_text(TWO_LINK.replace("torque_constant = 0.08", "torque_constant = nan"))
    assert main(["rig", "check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "axes[1].torque_constant" in err and "line" in err
    assert main(["rig", "check", str(tmp_path / "absent.toml")]) == 2
    assert "cannot be read" in capsys.readouterr().err
    bad.write_text("kinematics = \n")
    assert main(["rig", "check", str(bad)]) == 2
    assert "not valid TOML" in capsys.readouterr().err


def test_an_eds_without_the_cst_objects_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    eds = (EXAMPLES / "cia402-drive.eds").read_text()
    # drop the target torque object from a copy of the drive's EDS
    cut = re.sub(r"\[6071\]\n(?:[^\[\n][^\n]*\n)*", "", eds)
    cut = cut.replace("=0x6071\n", "=0x6072\n")
    (tmp_path / "drive.eds").write_text(cut)
    (tmp_path / "rig.toml").write_text(
        TWO_LINK.replace('eds = "cia402-drive.eds"', 'eds = "drive.eds"', 1)
    )
    assert main(["rig", "check", str(tmp_path / "rig.toml")]) == 2
    err = capsys.readouterr().err
    assert "EDS PROBLEM: has no object 0x6071" in err
    (tmp_path / "rig.toml").write_text(
        TWO_LINK.replace('eds = "cia402-drive.eds"', 'eds = "nowhere.eds"', 1)
    )
    with pytest.raises(RigFileError, match=r"axes\[0\]\.eds.*not found"):
        load_rig_file(tmp_path / "rig.toml")


@settings(max_examples=40, deadline=None)
@given(
    key=st.sampled_from(["counts_per_unit", "gear_ratio", "torque_constant", "rated_current"]),
    value=st.one_of(st.floats(max_value=0.0), st.just(float("inf"))),
    axis=st.sampled_from([0, 1]),
)
def test_any_non_positive_calibration_is_refused_by_name(key: str, value: float, axis: int) -> None:
    """Property: a calibration value that is not a finite positive number never loads, and
    the error names that axis's field."""
    lines = TWO_LINK.splitlines()
    hits = [n for n, line in enumerate(lines) if line.startswith(f"{key} =")]
    n = hits[axis]
    text = repr(value).replace("inf", "inf").replace("nan", "nan")
    lines[n] = f"{key} = {text}"
    with pytest.raises(RigFileError) as err:
        parse_rig_file("\n".join(lines), source="p.toml", base_dir=EXAMPLES)
    assert f"(axes[{axis}].{key})" in str(err.value)
    assert f"line {n + 1} " in str(err.value)
