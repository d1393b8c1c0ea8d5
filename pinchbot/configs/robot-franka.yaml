# The real rig: Franka Panda + soft asymmetric pinch fingers (see docs/deployment.md).
# Units: m, s, deg, N. Positions in the robot base frame (pinchbot/frames.py).
backend: franka
primitive:
  open_m: 0.04            # gripper open while approaching / retracting (4 cm)
  approach_m: 0.055       # intermediate pose 5.5 cm back along the approach axis
  force_n: 60.0           # grasp force limit while closing to d
  close_speed_m_s: 0.02
  open_speed_m_s: 0.05
  grasp_epsilon_m: 0.04
  wait_s: 1.0             # dwell closed
  rotate_s: 2.0           # per wrist step at the observation pose
  travel_s: 3.0           # observation <-> intermediate pose
  approach_s: 2.0         # intermediate -> pinch pose
  retract_s: 2.0          # pinch -> intermediate pose
  home_s: 4.0
  wrist_step_max_deg: 100.0
  observation_position_m: [0.625, 0.0, 0.325]
  observation_rz_deg: 0.0
  home_position_m: [0.6, 0.0, 0.165]
  teach_close_width_m: 0.002
safety:
  action_low: [0.46, -0.17, 0.085, -60.0, -30.0, -180.0, 0.002]
  action_high: [0.80, 0.16, 0.30, 60.0, 30.0, 360.0, 0.04]
  on_out_of_box: clip     # the workspace clip the simulator applies; "refuse" to stop instead
  box_low_m: [0.40, -0.25, 0.083]
  box_high_m: [0.85, 0.25, 0.45]
  min_tcp_height_m: 0.012       # TCP at least 12 mm above the stage top
  min_fingertip_height_m: 0.002 # fingertips never touch the stage
  tip_m: 0.012
  on_too_low: refuse
  on_rz_gap: clip         # the reference clips Rz in (207, 243) to the nearest window edge
  max_linear_speed_m_s: 0.25
  max_angular_speed_deg_s: 120.0
  max_gripper_speed_m_s: 0.1
  on_too_fast: clip       # slow the segment down to the limit
  max_force_n: 70.0       # Franka Hand continuous force
franka:
  hostname: 172.16.0.2
  tcp_from_ee_m: [0.0, 0.0, 0.0]  # Desk's end effector -> pad centre; measure it (deployment guide)
  relative_dynamics_factor: 0.15
  collision_torque_nm: 20.0
  collision_force_n: 30.0
  realtime: true
