"""The paper's three tests side by side: what the figures must show in each plant."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.sim.paper import format_figures, plot_paper_test, run_paper_test


def test_i_tracking_within_the_papers_three_centimetres() -> None:
    fig, _ = run_paper_test("i")
    ideal, real = fig["figures"]["ideal"], fig["figures"]["realistic"]
    assert real["max_error_cm"] <= 3.0  # the paper: position errors ≤ 3 cm
    assert ideal["rms_error_cm"] < real["rms_error_cm"]  # friction and noise cost accuracy
    # Fed forward, the rig's measured friction no longer makes the hand lag.
    assert fig["figures"]["compensated"]["rms_error_cm"] < 0.25 * real["rms_error_cm"]


def test_ii_push_measured_against_the_passive_baseline() -> None:
    fig, _ = run_paper_test("ii")
    ideal, real = fig["figures"]["ideal"], fig["figures"]["realistic"]
    a_h_cm = fig["radii_m"]["a_h"] * 100.0
    # Ideal plant (errata §6): s_xᵀ(C_x + f_h) ≤ 0, so the push can only reduce the velocity
    # error; nobody reaches the edge of H-DR, the push takes the hand no farther than rest.
    for patient in ("passive", "perpendicular", "parallel"):
        assert ideal[patient]["edge_fraction"] == 0.0
        assert ideal[patient]["max_r_cm"] < 0.25 * a_h_cm
    assert ideal["perpendicular"]["max_r_cm"] <= ideal["passive"]["max_r_cm"]
    # Realistic plant: friction alone takes a passive hand to the edge much of the time; the
    # perpendicular push keeps it there at least as often, the parallel push much less.
    assert real["passive"]["edge_fraction"] > 0.2
    assert real["perpendicular"]["edge_fraction"] >= real["passive"]["edge_fraction"]
    assert real["parallel"]["edge_fraction"] < real["perpendicular"]["edge_fraction"]
    assert real["parallel"]["hdr_fraction"] == pytest.approx(1.0)


def test_ii_shown_where_friction_does_not_decide_it() -> None:
    """The same rig with the law feeding its friction forward: the passive hand no longer
    rides the edge (43 % of the time in the realistic plant), so what the push does shows.
    It does not take the hand to the edge, against the paper's first observation: eq. (14)
    admits only force that reduces the sliding error, and a push across the path in H-DR
    (where ``s_x = δẋ``) is cancelled once it moves the hand (errata §6), as in the ideal
    plant. The push along the path keeps the hand around the centre of H-DR, the paper's
    second observation."""
    fig, _ = run_paper_test("ii")
    comp, real = fig["figures"]["compensated"], fig["figures"]["realistic"]
    a_h_cm = fig["radii_m"]["a_h"] * 100.0
    assert real["passive"]["edge_fraction"] > 0.2  # the realistic plant's friction lag
    assert comp["passive"]["edge_fraction"] == 0.0
    assert comp["passive"]["max_r_cm"] < 0.25 * a_h_cm
    assert comp["perpendicular"]["edge_fraction"] == 0.0
    assert comp["perpendicular"]["mean_r_over_a_h"] < 0.2
    for patient in ("passive", "perpendicular", "parallel"):
        assert comp[patient]["hdr_fraction"] == pytest.approx(1.0)
    assert comp["parallel"]["mean_r_over_a_h"] < 0.5
    text = format_figures(fig)
    assert "compensated" in text and "perpendicular" in text


def test_iii_spike_stops_in_the_safety_stop_only_with_real_actuators() -> None:
    fig, _ = run_paper_test("iii")
    ideal, real = fig["figures"]["ideal"], fig["figures"]["realistic"]
    assert ideal["stop_reason"] == "none" and ideal["max_error_cm"] < ideal["a_t_cm"]
    assert real["stop_reason"] == "entered SS-SR"
    assert real["final_region"] == "SS-SR" and real["final_speed_m_s"] < 1e-3
    assert real["actuator_saturated_samples"] > 0
    comp = fig["figures"]["compensated"]
    assert comp["stop_reason"] == "entered SS-SR" and comp["final_speed_m_s"] < 1e-3
    text = format_figures(fig)
    assert "ideal" in text and "realistic" in text and "S-SR" in text


def test_plot_is_a_small_png(tmp_path: Path) -> None:
    _, runs = run_paper_test("i")
    path = plot_paper_test("i", runs, tmp_path / "i.png")
    data = path.read_bytes()
    assert data.startswith(b"\x89PNG") and len(data) < 60_000


def test_unknown_paper_test() -> None:
    with pytest.raises(KeyError, match="iv"):
        run_paper_test("iv")
