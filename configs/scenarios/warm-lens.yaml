# A year of a cell whose focal length follows the seasonal temperature (±2e-5 relative, one
# period a year) on the wide preset, with θ0 errors of a few hundredths of a degree.
preset: wide
station: cell-4
sensor: ls-20
start: 2026-01-01T03:00:00Z
nights: 12
seed: 400
poses: 10
scan_frames: 40
pixel_sigma: 1.5
encoder_sigma_deg: 0.005
theta0_error_deg: [0.03, -0.02, 0.03, -0.03, 0.02, -0.03]
drift:
  - {param: focal_rel, value: [2.0e-5], profile: sinusoid, period_nights: 12}
