# The demo archive: one station, a week of nights, nothing drifting but the noise.
# `robocal demo` simulates it (into ./demo unless told otherwise) when it is absent.
preset: paper
station: cell-1
sensor: ls-01
start: 2026-12-01T02:00:00Z
nights: 7
seed: 1
poses: 8
scan_frames: 60
pixel_sigma: 1.5
encoder_sigma_deg: 0.0
