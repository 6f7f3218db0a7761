# A path over a saddle with two 4.5 mm bends (90° each) at 10 mm/s, started on the path:
# the shape a new user tries first. With travel tool_plane the tool keeps its speed
# through the bends; with tool_axis its wrist must yaw at v / r there, and the speed
# drops (benchmarks/results/closed_loop.md).
robot: irb120
tool: sanding_tool
workpiece: none
X_WP:
  translation: [0.35, -0.06, 0.12]
  rpy: [0.0, 0.0, 0.0]
path:
  source: saddle_bends
  generator_args: {leg_length: 0.03, bend_radius: 0.0045, bend_angle: 1.5708,
                   saddle_radius: 0.15}
  speed: 0.01
controller:
  travel: tool_plane
  heading: hold
station: !SimEgmStation {}
start_offset: [0.0, 0.0, 0.0]
