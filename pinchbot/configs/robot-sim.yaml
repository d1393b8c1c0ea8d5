# The simulator behind the robot interface, with the simulator's own rules: actions are clipped into
# the workspace and Rz wrapped exactly as PinchPot-v0 does, nothing else is refused, so
# `pinchbot run --robot sim` gives the episode `pinchbot eval` gives. Units: m, s, deg, N.
backend: sim
primitive:
  open_m: 0.04
  approach_m: 0.055
  force_n: 60.0
safety:
  on_out_of_box: clip
  box_low_m: [0.30, -0.35, 0.0]
  box_high_m: [1.00, 0.35, 0.60]
  min_tcp_height_m: -0.010      # the workspace's own floor (10 mm below the stage top)
  min_fingertip_height_m: -1.0  # no fingertip limit in the simulator
  on_too_low: clip
  on_rz_gap: clip
  on_too_fast: clip
