"""The simulated XY gantry (controller/sim/gantry.py) under the general law: its plant by
hand, tracking, the paper's test (iii) on it, and ``rehab sim --kinematics xy``."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from controller.cli import main
from controller.law import radii
from controller.sim import loop as L
from controller.sim import patients as pt
from controller.sim.gantry import (
    GANTRY_LAW,
    NOMINAL_GANTRY,
    TRUE_GANTRY,
    GantryPlant,
    gantry_metrics,
    run_gantry_scenario,
)
from controller.sim.paper import GANTRY_SPIKE_N, run_paper_test


def test_the_plant_by_hand() -> None:
    """A free carriage (no friction) pushed by its own mass in newtons for 1 s reaches
    1 m/s and 0.5 m (semi-implicit Euler: 0.5 · (1 + 1/n) m over n steps); a push below
    the Coulomb friction barely creeps (``tanh`` smoothing: ``v_ε atanh(F / F_c)``); the
    motor force is clipped at the peak, the hand's force is not."""
    ideal = GantryPlant.ideal()
    q, qd = np.zeros(2), np.zeros(2)
    u = np.array([TRUE_GANTRY.mass_x, 0.0])  # 1 m/s² on x
    for _ in range(1000):
        q, qd = ideal.step(q, qd, u, np.zeros(2), 1e-3)
    n = 1000 * ideal.substeps
    assert qd == pytest.approx([1.0, 0.0], abs=1e-12)
    assert q == pytest.approx([0.5 * (1.0 + 1.0 / n), 0.0], abs=1e-12)
    sticky = GantryPlant(
        arm=NOMINAL_GANTRY.__class__(mass_x=6.0, mass_y=2.5, viscous_x=0.0, viscous_y=0.0),
        coulomb=(3.0, 2.0),
    )
    q, qd = np.zeros(2), np.zeros(2)
    for _ in range(2000):
        q, qd = sticky.step(q, qd, np.array([2.0, 0.0]), np.zeros(2), 1e-3)
    creep = sticky.v_eps * np.arctanh(2.0 / 3.0)
    assert qd[0] == pytest.approx(creep, rel=1e-3)
    _, qd1 = ideal.step(np.zeros(2), np.zeros(2), np.array([1e4, 0.0]), np.zeros(2), 1e-3)
    assert qd1[0] == pytest.approx(1e4 * 1e-3 / TRUE_GANTRY.mass_x)  # the ideal motor: no peak
    limited = GantryPlant()
    _, qd2 = limited.step(
        np.zeros(2), np.zeros(2), np.array([1e4, 0.0]), np.array([0.0, 30.0]), 1e-3
    )
    assert qd2[0] < 151.0 * 1e-3 / TRUE_GANTRY.mass_x  # 150 N at most
    assert qd2[1] > 0.0  # the patient's push is the patient's


def _run(plant: GantryPlant, name: str = "assistive", **options: Any) -> dict[str, Any]:
    return gantry_metrics(run_gantry_scenario(name, plant=plant, **options))


def test_the_law_tracks_the_circle_on_the_gantry() -> None:
    """At ``a_h = 0`` with a passive patient the hand follows the 8 s circle within a cm on
    the ideal plant and with friction and noise (the restoring band's spring, not the model,
    sets that error); the motor forces stay within their peak and the estimate within the
    gantry's plausible box."""
    ideal = _run(GantryPlant.ideal(), duration=4.0)
    real = _run(GantryPlant(), duration=4.0)
    assert ideal["max_error_m"] < 0.01 and real["max_error_m"] < 0.01
    assert real["max_force_N"] <= 150.0
    box = NOMINAL_GANTRY.plausible_set()
    assert box.contains(np.array(real["theta_hat_final"]))


def test_a_spike_beyond_the_motors_ends_at_rest_in_the_safety_stop_region() -> None:
    """Paper test (iii) on the gantry: a spike the motors cannot oppose (600 N against
    150 N) drives the hand past ``a_t``; it comes to rest in SS-SR. The 2-link's 250 N
    spike the gantry's motors hold within R-DR."""
    big = pt.Spike(time=1.0, duration=0.3, magnitude=GANTRY_SPIKE_N)
    result = run_gantry_scenario("spike", plant=GantryPlant(), patient=big, duration=5.0)
    m = gantry_metrics(result)
    r = radii(GANTRY_LAW.replace(a_h=0.03))
    assert m["max_error_m"] > r.a_t
    assert m["final_region"] == "SS-SR" and m["final_speed_m_s"] < 1e-3
    held = _run(
        GantryPlant(), "spike", patient=pt.Spike(time=1.0, duration=0.3, magnitude=250.0),
        duration=4.0,
    )  # fmt: skip
    assert held["max_error_m"] < r.a_r and held["final_region"] != "SS-SR"
    # the log has the 2-link simulator's columns: the paper's band figures read it alike
    assert np.max(result.log[:, L.C_R]) == pytest.approx(m["max_error_m"])


def test_the_paper_test_iii_runs_on_the_gantry_in_every_plant() -> None:
    fig, runs = run_paper_test("iii", kinematics="xy")
    assert fig["kinematics"] == "xy" and set(fig["figures"]) == {
        "ideal",
        "realistic",
        "compensated",
    }
    for row in fig["figures"].values():
        assert row["final_region"] == "SS-SR" and row["final_speed_m_s"] < 1e-3
    assert all(run.result.log.shape[1] == L.N_COLS for run in runs)


def test_rehab_sim_runs_a_scenario_on_the_gantry(capsys: Any) -> None:
    assert (
        main(["sim", "--kinematics", "xy", "--scenario", "assistive", "--duration", "1", "--json"])
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert data["kinematics"] == "xy" and data["scenario"] == "assistive"
    assert data["duration_s"] == pytest.approx(1.0)
    assert main(["sim", "--kinematics", "xy", "--scenario", "assistive", "--duration", "1"]) == 0
    assert "on the XY gantry" in capsys.readouterr().out
