# Thirty nights of one cell: the laser plane tilts slowly as the season warms the sensor
# (0.001° a night about the camera's y axis, turning about the point where the plane meets the
# optical axis), and on night 15 (2026-11-16, nights counted from 0) a collision moves the
# sensor on the flange by 0.3 mm along the flange x axis. Everything else is stable.
preset: paper
station: cell-2
sensor: ls-07
start: 2026-11-01T02:00:00Z
nights: 30
seed: 20
poses: 8
scan_frames: 60
pixel_sigma: 1.5
drift:
  - {param: laser_plane_rot_deg, value: [0, 0.001, 0], profile: linear}
  - {param: hand_eye_t_mm, value: [0.3, 0, 0], profile: step, night: 15}
