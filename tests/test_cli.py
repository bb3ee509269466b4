"""Tests of the ``rehab`` command (controller.cli): regions, sim, bench and the console entry."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from controller.cli import main
from controller.sim.scenarios import SCENARIOS

REGIONS = ("H-DR", "R-DR", "TS-SR", "SS-SR")
SECTORS = ("RR", "PR", "CR")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
REHAB = Path(sys.executable).parent / "rehab"  # the console script installed for [project.scripts]


def run_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, Any]:
    """Run ``rehab argv`` in-process; it must succeed and print exactly one JSON object."""
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert code == 0, err
    data = json.loads(out)  # fails on anything besides one JSON value
    assert isinstance(data, dict)
    return data


def run_fail(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    """Run ``rehab argv`` in-process; it must exit 2 with a message on stderr only."""
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert code == 2
    assert out == ""
    assert "Traceback" not in err
    return err


def _exact_v(p: float) -> float:
    """The root of v (1 − v)² = p on (0, 1/3), where k_p = k1 (1 − v)² v falls to p k1."""
    lo, hi = 0.0, 1.0 / 3.0  # f(v) = v(1 − v)² − p increases from −p to 4/27 − p here
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid * (1.0 - mid) ** 2 < p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


# --- rehab regions ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("a_h", "a_i", "a_r"),
    [("0.2", 0.2768, 0.5199), ("0", 0.1914, 0.4799)],  # the paper's figures
)
def test_regions_paper_figures(
    capsys: pytest.CaptureFixture[str], a_h: str, a_i: float, a_r: float
) -> None:
    data = run_json(capsys, "regions", "--a-h", a_h, "--json")
    assert data["a_h"] == float(a_h)
    assert round(data["a_i"], 4) == a_i
    assert round(data["a_r"], 4) == a_r
    assert data["a_r_reading"] == "paper"
    # Independently: a_i = sqrt(a_h² + ln 3 / a), a_r = sqrt(a_h² + ln(1/p) / a).
    a, p, ah = data["a"], data["p"], float(a_h)
    assert data["a_i"] == pytest.approx(math.sqrt(ah**2 + math.log(3.0) / a), rel=1e-12)
    assert data["a_r"] == pytest.approx(math.sqrt(ah**2 - math.log(p) / a), rel=1e-12)
    assert data["a_t"] == pytest.approx(data["a_r"] + data["h_t"], rel=1e-12)


@pytest.mark.parametrize("a_h", ["0.2", "0"])
def test_regions_exact_reading_differs_in_fourth_digit(
    capsys: pytest.CaptureFixture[str], a_h: str
) -> None:
    paper = run_json(capsys, "regions", "--a-h", a_h, "--json")
    exact = run_json(capsys, "regions", "--a-h", a_h, "--a-r-reading", "exact", "--json")
    assert exact["a_r_reading"] == "exact"
    assert round(exact["a_r"], 4) != round(paper["a_r"], 4)
    assert round(exact["a_r"], 3) == round(paper["a_r"], 3)
    assert exact["a_i"] == paper["a_i"]  # the peak does not depend on the reading
    # Independently: the exact root of v (1 − v)² = p.
    ah, a = float(a_h), exact["a"]
    expected = math.sqrt(ah**2 - math.log(_exact_v(exact["p"])) / a)
    assert exact["a_r"] == pytest.approx(expected, rel=1e-9)


def test_regions_text_output(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["regions", "--a-h", "0.2"]) == 0
    out = capsys.readouterr().out
    for name in REGIONS:
        assert name in out
    assert "0.2768" in out
    assert "0.5199" in out


@pytest.mark.parametrize("command", ["regions", "sim"])
def test_a_h_out_of_range_exits_2(capsys: pytest.CaptureFixture[str], command: str) -> None:
    argv = ["regions"] if command == "regions" else ["sim", "--scenario", "assistive"]
    err = run_fail(capsys, *argv, "--a-h", "0.5")
    assert "a_h" in err
    assert "0.5" in err
    assert "0.3" in err  # upper end of the allowed range [0, 0.3] m
    assert "range" in err


# --- rehab sim ----------------------------------------------------------------------------

SIM_KEYS = {
    "time_fraction",
    "rms_error_m",
    "max_error_m",
    "max_human_force_N",
    "max_torque_Nm",
    "sector_fraction",
    "final_region",
    "final_speed_m_s",
    "guard_count",
    "max_vdot_free_W",
}


def _check_summary(data: dict[str, Any]) -> None:
    assert data.keys() >= SIM_KEYS
    tf = data["time_fraction"]
    assert set(tf) == set(REGIONS)
    assert all(0.0 <= v <= 1.0 for v in tf.values())
    assert sum(tf.values()) == pytest.approx(1.0, abs=1e-9)
    assert set(data["sector_fraction"]) == set(SECTORS)
    assert all(0.0 <= v <= 1.0 for v in data["sector_fraction"].values())
    assert data["final_region"] in REGIONS
    assert 0.0 <= data["rms_error_m"] <= data["max_error_m"]
    for key in ("max_human_force_N", "max_torque_Nm", "final_speed_m_s"):
        assert math.isfinite(data[key])
        assert data[key] >= 0.0
    assert isinstance(data["guard_count"], int)
    assert data["guard_count"] >= 0
    assert data["max_vdot_free_W"] is None or math.isfinite(data["max_vdot_free_W"])


def test_sim_assistive_json(capsys: pytest.CaptureFixture[str]) -> None:
    data = run_json(capsys, "sim", "--scenario", "assistive", "--duration", "5", "--json")
    _check_summary(data)
    assert data["rms_error_m"] < 0.03
    assert data["duration_s"] == pytest.approx(5.0, abs=0.01)


def test_sim_spike_ends_in_safety_stop(capsys: pytest.CaptureFixture[str]) -> None:
    data = run_json(capsys, "sim", "--scenario", "spike", "--json")
    _check_summary(data)
    assert data["final_region"] == "SS-SR"
    assert data["final_speed_m_s"] < 1e-2
    assert data["stop_reason"] == "entered SS-SR"
    assert data["max_human_force_N"] > 100.0  # the 250 N spike, Hill-scaled


def test_sim_unknown_scenario_lists_valid_ones(capsys: pytest.CaptureFixture[str]) -> None:
    err = run_fail(capsys, "sim", "--scenario", "nope")
    assert "nope" in err
    assert SCENARIOS  # the list below is not vacuous
    for name in SCENARIOS:
        assert name in err
    for name in ("assistive", "parallel", "perpendicular", "spike", "paper-i", "paper-iii"):
        assert name in err


def test_sim_plot_writes_png(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    target = tmp_path / "x.png"
    assert main(["sim", "--scenario", "assistive", "--plot", str(target)]) == 0
    out = capsys.readouterr().out
    assert target.is_file()
    content = target.read_bytes()
    assert len(content) > len(PNG_SIGNATURE)
    assert content.startswith(PNG_SIGNATURE)
    assert str(target) in out


def test_sim_plot_path_in_json(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    target = tmp_path / "y.png"
    data = run_json(
        capsys, "sim", "--scenario", "assistive", "--duration", "2", "--plot", str(target), "--json"
    )
    assert Path(data["plot"]) == target
    assert target.read_bytes().startswith(PNG_SIGNATURE)


def test_sim_paper_test_side_by_side(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    target = tmp_path / "paper-iii.png"
    data = run_json(capsys, "sim", "--scenario", "paper-iii", "--plot", str(target), "--json")
    assert data["test"] == "iii"
    assert "S-SR" in data["paper"]
    assert set(data["figures"]) == {"ideal", "realistic", "compensated"}
    assert data["figures"]["realistic"]["final_region"] == "SS-SR"
    assert data["figures"]["ideal"]["stop_reason"] == "none"
    assert target.read_bytes().startswith(PNG_SIGNATURE)
    assert main(["sim", "--scenario", "paper-i"]) == 0
    out = capsys.readouterr().out
    assert "ideal" in out and "realistic" in out and "≤ 3 cm" in out


def test_sim_paper_test_refuses_law_options(capsys: pytest.CaptureFixture[str]) -> None:
    err = run_fail(capsys, "sim", "--scenario", "paper-ii", "--a-h", "0.05")
    assert "paper-ii" in err


def test_sim_requires_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["sim"])
    assert info.value.code == 2
    assert "--scenario" in capsys.readouterr().err


# --- rehab bench --------------------------------------------------------------------------


def test_bench_json(capsys: pytest.CaptureFixture[str]) -> None:
    data = run_json(capsys, "bench", "--json", "--runtime-seconds", "3")
    for key in (
        "control_step_us_2dof",
        "control_step_us_general",
        "sim_step_us",
        "sim_realtime_factor",
        "machine_ref_min_us",
        "tick_work_p99_us",
        "rig_io_p50_us",
    ):
        value = data[key]
        assert isinstance(value, float)
        assert math.isfinite(value)
        assert value > 0.0
    assert data["machine_ref_min_us"] <= data["machine_ref_p50_us"]


# --- the installed console entry ----------------------------------------------------------


def test_console_entry_regions(tmp_path: Path) -> None:
    assert REHAB.is_file(), f"console script missing: {REHAB}"
    proc = subprocess.run(
        [str(REHAB), "regions", "--a-h", "0.2", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert round(data["a_i"], 4) == 0.2768
    assert round(data["a_r"], 4) == 0.5199


def test_console_entry_error_has_no_traceback(tmp_path: Path) -> None:
    proc = subprocess.run(
        [str(REHAB), "regions", "--a-h", "0.5"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert "a_h" in proc.stderr
    assert "0.5" in proc.stderr
    assert "0.3" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_module_entry(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "controller.cli", "sim", "--scenario", "nope"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        check=False,
    )
    assert proc.returncode == 2
    assert "assistive" in proc.stderr
    assert "Traceback" not in proc.stderr


# --- rehab faults (server.cli) ------------------------------------------------------------


def test_faults_parses_its_options() -> None:
    from server.cli import build_parser

    args = build_parser().parse_args(
        ["faults", "--only", "flood", "pg-gone", "--postgres", "postgresql://h/db", "--json", "f"]
    )
    assert args.command == "faults"
    assert (args.only, args.postgres, args.json) == (["flood", "pg-gone"], "postgresql://h/db", "f")


def test_faults_lists_every_fault_of_the_table(capfd: pytest.CaptureFixture[str]) -> None:
    """``rehab faults`` runs ``python -m benchmarks.faults`` as its own process."""
    from server.cli import main as rehab

    assert rehab(["faults", "--list"]) == 0
    out = capfd.readouterr().out
    names = [line.split()[0] for line in out.splitlines()]
    for name in ("baseline", "server-kill-20s", "pg-terminated", "pg-gone", "flood", "replays"):
        assert name in names
    assert "PostgreSQL only" in out.splitlines()[names.index("pg-gone")]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--only", "no-such-fault"], "unknown fault no-such-fault"),
        (["--only", "pg-terminated"], "need --postgres"),
    ],
)
def test_faults_refuses_what_it_cannot_run(
    capfd: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    from server.cli import main as rehab

    assert rehab(["faults", *argv]) == 2  # refused before any fault's process starts
    out, err = capfd.readouterr()
    assert out == "" and message in err and "Traceback" not in err


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "5.5", "soon"])
def test_controller_watchdog_outside_its_range_exits_2(
    capsys: pytest.CaptureFixture[str], value: str
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["controller", "--rig", "rig-1", "--sim", "--watchdog", value])
    assert exc.value.code == 2
    assert "--watchdog" in capsys.readouterr().err


def test_controller_watchdog_parses_and_defaults_to_the_runtime_limit() -> None:
    from controller.cli import build_parser
    from controller.runtime.limits import RuntimeLimits

    args = build_parser().parse_args(["controller", "--rig", "rig-1", "--sim", "--watchdog", "2"])
    assert args.watchdog == 2.0
    default = build_parser().parse_args(["controller", "--rig", "rig-1", "--sim"])
    assert default.watchdog == 0.25  # the runtime's own limit (docs/control-law.md)
    assert RuntimeLimits().watchdog_s == 0.25


def test_the_router_logs_through_zenoh_as_rust_log_asks(tmp_path: Path) -> None:
    """``RUST_LOG`` reaches Zenoh's own log (the ACL's decisions are logged there at trace
    level, docs/deploy.md): at ``info`` the router says where it can be reached, before its
    own start line (which proves the output was read)."""
    import os
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "REHAB_DEMO": "1", "RUST_LOG": "info", "NO_COLOR": "1"}
    router = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"],
        env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    lines: list[str] = []
    try:
        assert router.stdout is not None
        for line in router.stdout:
            lines.append(line)
            if "zenoh router listening" in line:
                break
    finally:
        router.terminate()
        router.wait(timeout=20)
    assert any("zenoh router listening" in line for line in lines), lines
    assert any(f"Zenoh can be reached at: tcp/127.0.0.1:{port}" in line for line in lines), lines


def test_rehab_server_ends_its_worker_processes_on_a_clean_shutdown(tmp_path: Path) -> None:
    """``rehab server`` starts the what-if worker (and with it multiprocessing's resource
    tracker); Ctrl-C ends the server and both (a worker of ~230 MB outlived it)."""
    import os
    import signal
    import socket
    import time

    import httpx

    from server.web import WEB_ROOT
    from tests.test_demo import _alive, _children

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {**os.environ, "REHAB_DEMO": "1", "REHAB_ZENOH_ENABLED": "false",
           "REHAB_DATABASE_URL": f"sqlite:///{tmp_path / 'server.db'}",
           "REHAB_WEB_DIR": str(WEB_ROOT / "dist")}  # fmt: skip
    server = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "server", "--port", str(port)],
        env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    children: set[int] = set()
    try:
        end = time.monotonic() + 120.0
        while len(children) < 2 and time.monotonic() < end:  # the worker and the tracker
            children |= _children(server.pid)
            time.sleep(0.2)
        assert len(children) >= 2, children  # the path: the children exist
        assert httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=30).status_code == 200
        server.send_signal(signal.SIGINT)
        server.wait(timeout=60)
        end = time.monotonic() + 30.0
        while any(_alive(c) for c in children) and time.monotonic() < end:
            time.sleep(0.2)
        assert [c for c in children if _alive(c)] == []
    finally:
        if server.poll() is None:
            server.kill()
        for pid in children:  # nothing left behind for the next test
            if _alive(pid):
                subprocess.run(["kill", "-9", str(pid)], check=False)
