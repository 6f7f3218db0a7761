# A 3-pass raster with 4 mm U-turns (passes 4 mm apart, 80 mm long) on a plane at
# 10 mm/s, started on the path: the tightest turns a finishing raster asks for. With
# travel tool_plane and heading hold the tool runs the middle pass along -Y_E instead of
# turning round (the paper's Fig. 5).
robot: irb120
tool: sanding_tool
workpiece: none
X_WP:
  translation: [0.35, -0.06, 0.12]
  rpy: [0.0, 0.0, 0.0]
path:
  source: raster
  generator_args: {passes: 3, pass_spacing: 0.004, pass_length: 0.08}
  speed: 0.01
controller:
  travel: tool_plane
  heading: hold
station: !SimEgmStation {}
start_offset: [0.0, 0.0, 0.0]
