"""The comparison of the converging path with the baselines: its cases (every controller
on the same paths through the same disturbances), the scenario of each case, and the
ratios and summary its table shows. ``benchmarks/compare.py`` runs them all and writes
the results; ``notebooks/comparing_controllers.ipynb`` runs a few.

Controllers (controller.scheme): converging_path (Wen & Pagilla), time_tracking (reference
P̄(t) on the clock, feed-forward + proportional feedback), closest_point (foot-point
tangent + correction along the normal, Micaelli–Samson style), vector_field
(singularity-free guiding vector field, Yao et al.). Every baseline converges at the rate
|β_s| of the scenario, tracks the orientation with gain k1, and gets the same speed
profile, angular caps and latency lead as the converging path.

Paths: the shipped scenarios blade_sanding, gear_flank, helix, vertical_stretch.
Disturbances:

- start_off: the scenario's start, 10 mm beside the path;
- workpiece_shift: the workpiece (and the path on it) 5 mm from where the model says,
  along the surface normal at the path start (the surface is further away: the tool starts
  5 mm above it), the arm starting where the model's path starts;
- stall: start on the path, the arm held for 0.5 s at mid-path;
- noise: start on the path, the pose the controller sees with Gaussian noise (0.1 mm,
  1 mrad per axis, every tick).
"""

import dataclasses
import math

import numpy as np

from drake_pathfollow.analysis.display_units import DisplayUnit, Header
from drake_pathfollow.control.speed_profile import SpeedProfile
from drake_pathfollow.models import HomePositions, MakeRobotPlant, ModelsDirectory, TcpFrame
from drake_pathfollow.scenario import CONTROLLER_SCHEMES, LoadScenario, Scenario
from drake_pathfollow.planning.scenario_path import MakeDesiredPath
from drake_pathfollow.planning.start_pose import SolveStartPositions

SCENARIOS = ModelsDirectory() / "scenarios"
PATHS = {"blade_sanding": "blade raster, 8 mm/s",
         "gear_flank": "gear flank, 2 mm/s",
         "helix": "helix, 10 mm/s",
         "vertical_stretch": "vertical stretch, 8 mm/s"}
DISTURBANCES = {
    "start_off": "start 10 mm beside the path",
    "workpiece_shift": "workpiece 5 mm from the model, along the normal",
    "stall": "arm stalled 0.5 s at mid-path (start on the path)",
    "noise": "measurement noise 0.1 mm / 1 mrad (start on the path)",
}
CONTROLLER_LABELS = {"converging_path": "converging path",
                     "time_tracking": "time tracking",
                     "closest_point": "closest point",
                     "vector_field": "vector field",
                     "converging_path_paper": "converging path, paper (no tilt cap)"}
# The paper's converging path without this package's cap on the tangent's lean out of the
# surface (max_tilt_angle = π/2), run where the cap matters: a start above the surface.
PAPER_VARIANT = "converging_path_paper"
PAPER_VARIANT_DISTURBANCES = ("workpiece_shift",)
REFERENCE = "converging_path"
WORKPIECE_SHIFT = 0.005  # m
STALL_DURATION = 0.5  # s
NOISE_POSITION = 1e-4  # m
NOISE_ROTATION = 1e-3  # rad

# The table's columns, (metrics key, name, format); the scale and unit come from the key
# (analysis.display_units).
_COLUMNS = [
    ("cross_track_rms_m", "rms", "{:.4f}"),
    ("tracking_cross_track_max_m", "max on path", "{:.4f}"),
    ("speed_mean_mps", "speed mean", "{:.2f}"),
    ("speed_std_mps", "speed std", "{:.3f}"),
    ("speed_max_mps", "speed max", "{:.2f}"),
    ("speed_max_overall_mps", "speed max, whole run", "{:.1f}"),
    ("overshoot_m", "overshoot", "{:.3f}"),
    ("convergence_time_s", "converged after", "{:.2f}"),
    ("arrival_normal_speed_mps", "normal speed on arrival", "{:.2f}"),
    ("ik_alpha_min", "ik α min", "{:.3f}"),
    ("tick_compute_p50_s", "tick p50", "{:.3f}"),
]
# (metrics key, header, scale, format)
COLUMNS = [(key, Header(key, name), DisplayUnit(key).scale, fmt)
           for key, name, fmt in _COLUMNS]


@dataclasses.dataclass
class Case:
    path: str
    disturbance: str
    controller: str


def Cases(quick: bool) -> list[Case]:
    paths = ["gear_flank"] if quick else list(PATHS)
    cases = []
    for path in paths:
        for disturbance in DISTURBANCES:
            cases += [Case(path, disturbance, controller) for controller in CONTROLLER_SCHEMES]
            if disturbance in PAPER_VARIANT_DISTURBANCES:
                cases.append(Case(path, disturbance, PAPER_VARIANT))
    return cases


def _NominalStart(scenario: Scenario, path) -> list[float]:
    """The joint angles with the tool at the start of the model's ``path`` (no offset)."""
    plant = MakeRobotPlant(scenario.robot, scenario.tool)
    q = SolveStartPositions(plant, TcpFrame(plant), path, [0.0, 0.0, 0.0],
                            HomePositions(scenario.robot), scenario.controller.travel_axis_E,
                            scenario.controller.approach_axis_E)
    return [float(x) for x in q]


def MakeCaseScenario(case: Case) -> Scenario:
    """The scenario of one case: the path's shipped scenario, the controller, the
    disturbance."""
    scenario = LoadScenario(filename=SCENARIOS / f"{case.path}.yaml")
    if case.controller == PAPER_VARIANT:
        scenario.controller.scheme = "converging_path"
        scenario.controller.max_tilt_angle = math.pi / 2
    else:
        scenario.controller.scheme = case.controller
    if case.disturbance == "start_off":
        return scenario
    scenario.start_offset = [0.0, 0.0, 0.0]
    if case.disturbance == "workpiece_shift":
        model_path = MakeDesiredPath(scenario)
        scenario.initial_joints = _NominalStart(scenario, model_path)
        # The surface is further from the tool than modelled: the true path lies 5 mm
        # along −n (the direction the tool presses in) from the model's.
        normal = model_path.normal(0.0)
        shift = -WORKPIECE_SHIFT * normal / np.linalg.norm(normal)
        scenario.X_WP.translation = [float(x) for x in
                                     np.asarray(scenario.X_WP.translation) + shift]
    elif case.disturbance == "stall":
        path = MakeDesiredPath(scenario)
        control = scenario.controller
        ramp = SpeedProfile(scenario.path.speed, control.max_acceleration,
                            control.max_jerk).ramp_time
        scenario.disturbances.stall_at = ramp + 0.5 * path.duration
        scenario.disturbances.stall_duration = STALL_DURATION
    elif case.disturbance == "noise":
        scenario.disturbances.measurement_noise_position = NOISE_POSITION
        scenario.disturbances.measurement_noise_rotation = NOISE_ROTATION
    else:
        raise ValueError(f"unknown disturbance '{case.disturbance}'")
    return scenario


def AddRatios(results: list) -> None:
    """result["ratios"][key] = value / the converging path's value on the same path and
    disturbance (None where either is missing or the reference is 0)."""
    reference = {(r["case"]["path"], r["case"]["disturbance"]): r["metrics"]
                 for r in results if r["case"]["controller"] == REFERENCE}
    for result in results:
        base = reference.get((result["case"]["path"], result["case"]["disturbance"]), {})
        ratios = {}
        for key, *_ in COLUMNS:
            value, ref = result["metrics"].get(key), base.get(key)
            # A ratio says "how many times the converging path's" only between values of
            # one sign (a negative normal speed is a tool moving away from the path).
            numbers = (isinstance(value, (int, float)) and isinstance(ref, (int, float))
                       and not isinstance(value, bool))
            ratios[key] = (float(value) / float(ref)
                           if numbers and ref > 0 and value >= 0 else None)
        result["ratios"] = ratios


# The claims the summary tabulates: (disturbance, metrics key) pairs.
SUMMARY = [
    ("start_off", "speed_max_overall_mps"),
    ("start_off", "arrival_normal_speed_mps"),
    ("start_off", "convergence_time_s"),
    ("start_off", "cross_track_rms_m"),
    ("workpiece_shift", "speed_max_overall_mps"),
    ("workpiece_shift", "arrival_normal_speed_mps"),
    ("workpiece_shift", "overshoot_m"),
    ("workpiece_shift", "ik_alpha_min"),
    ("stall", "speed_max_mps"),
    ("stall", "tracking_cross_track_max_m"),
    ("noise", "cross_track_rms_m"),
    ("noise", "speed_max_mps"),
    ("start_off", "tick_compute_p50_s"),
]


def SummaryLines(results: list) -> list[str]:
    """A table of the median (and range) over the paths of each baseline's ratio to the
    converging path, for the metrics the paper's claims are about."""
    headers = {key: header for key, header, *_ in COLUMNS}
    baselines = [c for c in CONTROLLER_SCHEMES if c != REFERENCE] + [PAPER_VARIANT]
    lines = ["| disturbance | metric | converging path (values) | "
             + " | ".join(f"{CONTROLLER_LABELS[c]} ÷ converging path" for c in baselines)
             + " |", "|" + "---|" * (3 + len(baselines))]
    scales = {key: (scale, fmt) for key, _, scale, fmt in COLUMNS}
    for disturbance, key in SUMMARY:
        scale, fmt = scales[key]
        reference = [r["metrics"].get(key) for r in results
                     if r["case"]["disturbance"] == disturbance
                     and r["case"]["controller"] == REFERENCE]
        values = ", ".join("—" if v is None else fmt.format(v * scale) for v in reference)
        cells = [disturbance, headers[key], values]
        for controller in baselines:
            ratios = [r["ratios"].get(key) for r in results
                      if r["case"]["disturbance"] == disturbance
                      and r["case"]["controller"] == controller]
            ratios = [x for x in ratios if x is not None]
            if not ratios:
                cells.append("—")
                continue
            cells.append(f"{np.median(ratios):.2g}× ({min(ratios):.2g}–{max(ratios):.2g})")
        lines.append("| " + " | ".join(cells) + " |")
    return lines
