# Thirty nights in which nothing drifts: only pixel noise and a little encoder noise differ
# from night to night. A drift analysis must raise no alert on it.
preset: paper
station: cell-3
sensor: ls-11
start: 2026-11-01T02:00:00Z
nights: 30
seed: 300
poses: 8
scan_frames: 60
pixel_sigma: 1.5
encoder_sigma_deg: 0.002
