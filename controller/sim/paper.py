"""The paper's three pilot tests, side by side: what the paper reports, and what the
simulator shows in an ideal plant and in the realistic one (``rehab sim --scenario paper-i``).

- Test (i), robot-dominant tracking, ``a_h = 0``, passive patient: position error.
- Test (ii), free band H-DR with the patient pushing 5 N across the path and along it,
  measured against a passive patient on the same rig (the baseline), so that what the push
  itself does is visible: the share of time at the edge of H-DR (``r > 0.8 a_h``) and the
  mean ``r / a_h`` over the pushing window.
- Test (iii), a force spike from H-DR: does the hand end, at rest, in S-SR?

The ideal plant is the true arm with no friction, no noise and motors that never saturate;
the realistic plant adds viscous and Coulomb friction, force and velocity noise and the
40 / 25 N·m actuator limits, with the law unaware of the friction (as the paper's was);
``compensated`` is the same realistic rig with the law feeding the rig's measured friction
forward (the product's simulator default), where test (ii) measures the push rather than
the friction lag. All run the clinically sized preset, not the paper's radii (half a metre
does not fit the rig; see ``docs/control-law.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.law import Region, radii
from controller.sim import loop as L
from controller.sim import patients as pt
from controller.sim.gantry import GantryPlant, GantryResult, gantry_metrics, run_gantry_scenario
from controller.sim.metrics import metrics
from controller.sim.plant import PlantParams
from controller.sim.scenarios import SCENARIOS, TRUE_ARM, SimResult, scenario_params, simulate

#: Where the push of test (ii) has fully set in (it fades in over 0.5 s from t = 1 s).
PUSH_WINDOW_START = 2.0
#: ``r / a_h`` above which the hand counts as "at the edge of H-DR".
EDGE = 0.8

PAPER_SAYS = {
    "i": "The actual trajectory of the system goes around the desired one ... with position "
    "errors ≤ 3 cm. High oscillations of position errors are due to high frictions and "
    "unfiltered data.",
    "ii": "When human forces are perpendicular to the desired trajectory at the center of "
    "H-DR, system is pushed to and stays mostly at the edge of H-DR ... When human forces are "
    "along the desired direction, end-effector is moving around H-DR center.",
    "iii": "... pushing the end-effector using a large human force spike ... into the S-SR. "
    "It can be shown ... that the system stops in the S-SR after forced into this area as "
    "desired.",
}
TITLES = {
    "i": "test (i): robot-dominant tracking, a_h = 0, passive patient",
    "ii": "test (ii): free band, 5 N push across / along the path vs a passive patient",
    "iii": "test (iii): force spike from H-DR into S-SR",
}
PLANTS = ("ideal", "realistic", "compensated")


@dataclass
class PaperRun:
    """One run of a paper test: which plant, which patient, the result."""

    plant: str
    patient: str
    result: SimResult | GantryResult


def _plant(name: str) -> PlantParams:
    return PlantParams.ideal(TRUE_ARM) if name == "ideal" else PlantParams(arm=TRUE_ARM)


#: Test (iii) on the gantry: its motors (150 / 100 N) cancel the 2-link's 250 N spike
#: within R-DR, so the spike is 4× the x motor's peak, as 250 N is several times what the
#: arm's 40 / 25 N·m motors can oppose.
GANTRY_SPIKE_N = 600.0


def _run(
    scenario: str,
    plant: str,
    patient: pt.PatientModel | None,
    seed: int,
    kinematics: str = "two-link",
) -> SimResult | GantryResult:
    sc = SCENARIOS[scenario]
    if kinematics == "xy":
        if scenario == "spike" and patient is None:
            patient = pt.Spike(time=4.0, duration=0.3, magnitude=GANTRY_SPIKE_N)
        return run_gantry_scenario(
            scenario,
            plant=GantryPlant.ideal() if plant == "ideal" else GantryPlant(),
            feed_friction=plant == "compensated",
            patient=patient,
            seed=seed,
        )
    return simulate(
        scenario_params(sc),
        sc.trajectory(),
        patient if patient is not None else sc.patient(),
        duration=sc.duration,
        plant=_plant(plant),
        seed=seed,
        name=scenario,
        friction="plant" if plant == "compensated" else None,
    )


def runs(key: str, seed: int = 0, kinematics: str = "two-link") -> list[PaperRun]:
    """Every run test ``key`` (``"i"``, ``"ii"``, ``"iii"``) needs, in each plant, on the
    2-link arm or (``kinematics="xy"``) the XY gantry (``controller.sim.gantry``)."""
    if key not in TITLES:
        raise KeyError(f"unknown paper test {key!r}; valid: i, ii, iii")
    out: list[PaperRun] = []
    k = kinematics
    for plant in PLANTS:
        if key == "i":
            out.append(PaperRun(plant, "passive", _run("assistive", plant, None, seed, k)))
        elif key == "ii":
            passive = _run("perpendicular", plant, pt.Passive(), seed, k)
            out.append(PaperRun(plant, "passive", passive))
            out.append(
                PaperRun(plant, "perpendicular", _run("perpendicular", plant, None, seed, k))
            )
            out.append(PaperRun(plant, "parallel", _run("parallel", plant, None, seed, k)))
        else:
            out.append(PaperRun(plant, "spike", _run("spike", plant, None, seed, k)))
    return out


def band_figures(result: SimResult | GantryResult) -> dict[str, float]:
    log = result.log
    a_h = result.params.a_h
    window = log[:, L.C_T] >= PUSH_WINDOW_START
    ratio = log[window, L.C_R] / a_h
    region = log[window, L.C_REGION]
    return {
        "edge_fraction": float(np.mean(ratio > EDGE)),
        "mean_r_over_a_h": float(np.mean(ratio)),
        "hdr_fraction": float(np.mean(region == Region.HDR.code)),
        "max_r_cm": float(np.max(log[window, L.C_R]) * 100.0),
    }


def figures(key: str, paper_runs: list[PaperRun]) -> dict[str, Any]:
    """JSON-ready figures of test ``key`` from its runs: per plant (and per patient)."""
    table: dict[str, Any] = {}
    for run in paper_runs:
        result = run.result
        if isinstance(result, GantryResult):
            m = gantry_metrics(result)
            m |= {
                "stop_reason": "none",  # the law alone: the runtime's monitor is not simulated
                "stop_time_s": None,
                "actuator_saturated_samples": int(np.sum(result.log[:, L.C_ASAT] != 0)),
            }
            effort, unit = m["max_force_N"], "N"
        else:
            m = metrics(result)
            effort, unit = m["max_torque_Nm"], "N·m"
        if key == "i":
            row = {
                "rms_error_cm": m["rms_error_m"] * 100.0,
                "max_error_cm": m["max_error_m"] * 100.0,
                "max_effort": effort,
                "effort_unit": unit,
            }
            table[run.plant] = row
        elif key == "ii":
            table.setdefault(run.plant, {})[run.patient] = band_figures(run.result)
        else:
            r = radii(run.result.params)
            table[run.plant] = {
                "stop_reason": m["stop_reason"],
                "stop_time_s": m["stop_time_s"],
                "final_region": m["final_region"],
                "final_speed_m_s": m["final_speed_m_s"],
                "max_error_cm": m["max_error_m"] * 100.0,
                "a_t_cm": r.a_t * 100.0,
                "max_human_force_N": m["max_human_force_N"],
                "actuator_saturated_samples": m["actuator_saturated_samples"],
            }
    return {
        "test": key,
        "title": TITLES[key],
        "paper": PAPER_SAYS[key],
        "radii_m": radii(paper_runs[0].result.params).as_dict(),
        "figures": table,
    }


def run_paper_test(
    key: str, seed: int = 0, kinematics: str = "two-link"
) -> tuple[dict[str, Any], list[PaperRun]]:
    """Figures and runs of paper test ``key`` on the 2-link arm or the XY gantry."""
    paper_runs = runs(key, seed, kinematics)
    fig = figures(key, paper_runs)
    fig["kinematics"] = kinematics
    return fig, paper_runs


def format_figures(fig: dict[str, Any]) -> str:
    """A plain-text table of :func:`figures`."""
    key, table = fig["test"], fig["figures"]
    on = " (XY gantry)" if fig.get("kinematics") == "xy" else ""
    lines = [fig["title"] + on, f"  paper: {fig['paper']}"]
    if key == "i":
        for plant, row in table.items():
            lines.append(
                f"  {plant:11s}  RMS error {row['rms_error_cm']:.2f} cm, max "
                f"{row['max_error_cm']:.2f} cm, max "
                f"{'force' if row['effort_unit'] == 'N' else 'torque'} {row['max_effort']:.1f} "
                f"{row['effort_unit']}"
            )
    elif key == "ii":
        a_h = fig["radii_m"]["a_h"] * 100.0
        lines.append(
            f"  a_h = {a_h:.1f} cm; from t = {PUSH_WINDOW_START:g} s; edge = r > {EDGE:g} a_h"
        )
        for plant, rows in table.items():
            for patient, row in rows.items():
                lines.append(
                    f"  {plant:11s} {patient:13s} at the edge {row['edge_fraction'] * 100:5.1f} %"
                    f"  mean r/a_h {row['mean_r_over_a_h']:.2f}"
                    f"  in H-DR {row['hdr_fraction'] * 100:5.1f} %  max r {row['max_r_cm']:.2f} cm"
                )
    else:
        for plant, row in table.items():
            when = "" if row["stop_time_s"] is None else f" at {row['stop_time_s']:.2f} s"
            lines.append(
                f"  {plant:11s}  stop: {row['stop_reason']}{when}; final region "
                f"{row['final_region']}, final speed {row['final_speed_m_s']:.4f} m/s; max r "
                f"{row['max_error_cm']:.1f} cm (a_t {row['a_t_cm']:.1f} cm); actuator "
                f"saturated {row['actuator_saturated_samples']} samples"
            )
    return "\n".join(lines)


def plot_paper_test(key: str, paper_runs: list[PaperRun], path: str | Path) -> Path:
    """A small PNG: ``‖Δx‖`` over time against the region radii, one panel per plant (ideal,
    realistic, compensated; test ii: the passive baseline and both pushes overlaid)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(PLANTS), figsize=(10.5, 2.8), sharey=True)
    colours = {"passive": "#757575", "perpendicular": "#1e88e5", "parallel": "#43a047"}
    for ax, plant in zip(axes, PLANTS, strict=True):
        r = radii(paper_runs[0].result.params)
        for run in (p for p in paper_runs if p.plant == plant):
            log = run.result.log
            label = run.patient if key == "ii" else "‖Δx‖"
            colour = colours.get(run.patient, "#1e88e5")
            ax.plot(log[:, L.C_T], log[:, L.C_R] * 100.0, lw=0.8, color=colour, label=label)
        for value, colour, name in (
            (r.a_h, "#4caf50", "a_h"),
            (r.a_r, "#ffb300", "a_r"),
            (r.a_t, "#e53935", "a_t"),
        ):
            if value > 0.0 and (key != "ii" or name == "a_h"):
                ax.axhline(value * 100.0, color=colour, lw=0.8, ls="--")
                ax.text(0.2, value * 100.0, name, color=colour, fontsize=7, va="bottom")
        ax.set_title(f"{plant} plant", fontsize=9)
        ax.set_xlabel("t (s)", fontsize=8)
        ax.tick_params(labelsize=7)
        if key == "ii":
            ax.legend(fontsize=6, loc="upper right")
    axes[0].set_ylabel("‖Δx‖ (cm)", fontsize=8)
    fig.suptitle(TITLES[key], fontsize=9)
    fig.tight_layout()
    fig.savefig(target, dpi=80)
    plt.close(fig)
    return target
