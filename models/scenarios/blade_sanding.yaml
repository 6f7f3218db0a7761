# Sanding a turbine-blade-like surface with a serpentine path (the paper's Fig. 5), on the
# simulated IRB 120 with an ABB-like controller lag, starting 10 mm off the path.
robot: irb120
tool: sanding_tool
workpiece: blade
# The blade's frame P in the robot base frame W: 0.35 m in front, 0.1 m up.
X_WP:
  translation: [0.35, -0.06, 0.10]
  rpy: [0.0, 0.0, 0.0]
path:
  # Three passes A->B, C->D, E->F over the upper surface, joined by U-turns.
  source: blade_raster
  generator_args: {passes: 3}
  # Tool speed along the path, m/s (the paper's 8 mm/s).
  speed: 0.008
  tolerance: 1.0e-6
controller:
  # converging_path: the paper's scheme. Or a baseline to compare it with (see
  # benchmarks/results/compare.md): time_tracking, closest_point, vector_field.
  scheme: converging_path
  # Convergence rate of the converging path, 1/s (< 0): larger magnitude, faster approach.
  beta_s: -2.0
  # Gains of the direction law and of the tool roll, 1/s.
  k1: 8.0
  k2: 8.0
  k_roll: 8.0
  # How the tool travels: tool_plane (the default) translates along the converging
  # path within the tool's X_E-Y_E plane, the approach axis on the surface normal;
  # heading hold leaves the heading to the arm with joint 6 still, so on the middle pass
  # the tool travels along -Y_E (the paper's Fig. 5) instead of turning round at each
  # U-turn. tool_axis: the paper's eq. 12, the tool turned onto the path (joint 6 turns
  # by 193° over this raster). follow / reverse: see README, "Travel modes".
  travel: tool_plane
  heading: hold
  # tool_axis's direction law: sphere, singularity-free, the default (within 0.15 % of
  # the paper's law on every benchmark path, and the only one that completes a vertical
  # stretch); theta_psi: the paper's law.
  direction_law: sphere
  # The tool travels along +Y_E and presses along +Z_E (into the surface).
  travel_axis_E: [0.0, 1.0, 0.0]
  approach_axis_E: [0.0, 0.0, 1.0]
  # Limits of the ramp from rest and of the stop at the path end.
  max_acceleration: 0.05
  max_jerk: 1.0
station: !SimEgmStation
  # EGM cycle and plant step, s.
  egm_period: 0.004
  plant_time_step: 0.001
  # ABB controller lag: pure delay + first-order time constant, s.
  delay: 0.008
  time_constant: 0.006
  kinematic: false
# Start the tool 10 mm beside the path start, on the surface (pushed off the path).
start_offset: [0.0, -0.010, 0.0]
# Disturbances injected into a simulated run (all off here; benchmarks/compare.py uses
# them): noise on the pose the controller sees (m, rad, per axis, every tick) and a stall
# of the arm (from stall_at, s, for stall_duration, s; negative stall_at: none).
disturbances:
  measurement_noise_position: 0.0
  measurement_noise_rotation: 0.0
  noise_seed: 0
  stall_at: -1.0
  stall_duration: 0.5
