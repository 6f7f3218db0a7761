# A small study: the converging path's convergence rate beta_s at two speeds, on one pass
# of the blade (the shipped blade_sanding scenario, from 10 mm beside the path), 6 cases.
#
#   drake-pathfollow sweep sweep_example --out out/sweep_example   (a shipped spec: this file)
#   (or drake-pathfollow sweep models/studies/sweep_example.yaml, from the repository)
#
# writes out/sweep_example/study.md, .csv, .json, study_<field>.png and cases/*.json.
# Fields are dotted paths into the Scenario dataclass (drake_pathfollow/scenario.py).
name: convergence rate and speed, one blade pass
# A file relative to this spec, or the name of a shipped scenario (models/scenarios).
scenario: blade_sanding
# Applied to every case.
set:
  path.generator_args.passes: 1
# The full cross product: 2 x 3 cases.
grid:
  path.speed: [0.008, 0.02]
  controller.beta_s: [-1.0, -2.0, -4.0]
# Random draws instead of (or, combined with every grid point, on top of) the grid. Draw
# fields that act in this scenario: with travel tool_plane (blade_sanding's) k1, k2 and
# direction_law do nothing, and noise_seed nothing without measurement noise (the sweep
# warns of both). Samples drawn twice run once.
# samples:
#   count: 8
#   seed: 1
#   fields:
#     controller.k_roll: {low: 4.0, high: 16.0}
#     disturbances.measurement_noise_position: {choices: [0.0, 0.0001]}
