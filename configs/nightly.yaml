# yaml-language-server: $schema=robocal-pipeline.schema.json
#
# The nightly calibration of a robot cell: camera, laser plane, hand–eye X and robot–world Z
# from the board poses, then the reference sphere from the scan, for every session of the
# archive. `robocal validate configs/nightly.yaml` checks it; `robocal explain` shows the graph.
# Relative paths are taken from this file's directory; ${VAR:-default} reads the environment.
format: robocal-pipeline/1
archive: ${ROBOCAL_ARCHIVE:-../demo}
out: ${ROBOCAL_OUT:-../out}

stages:
  # Images: decoded lazily, one at a time by each consumer, and dropped after use.
  - {id: board, kind: decode, inputs: {path: session.board_images}}
  - {id: laser, kind: decode, inputs: {path: session.stripe_images}}
  - {id: scan_images, kind: decode, inputs: {path: session.scan_images}}

  - id: detect
    kind: circles
    inputs: {image: board.image}
    params: {threshold: 0.2, min_area_px: 12}
  # Board stripes: only the light inside each pose's board outline (from its circles).
  - id: stripes
    kind: stripe
    inputs: {stripe: laser.image, board: board.image, views: detect.views}

  - id: intrinsics
    kind: intrinsics
    inputs: {views: detect.views}
    params: {distortion: k1k2p1p2, centroid_bias: true}
  - id: extrinsics
    kind: extrinsics
    inputs: {camera: intrinsics.camera, views: detect.views}
  - id: plane
    kind: laser_plane
    inputs: {camera: intrinsics.camera, views: detect.views, poses: extrinsics.poses, stripes: stripes.centres}
  - id: handeye
    kind: handeye
    inputs: {camera: intrinsics.camera, views: detect.views, robot: session.robot, poses: extrinsics.poses}
  - id: refine
    kind: joint_refine
    inputs:
      views: detect.views
      camera: intrinsics.camera
      poses: extrinsics.poses
      stripes: stripes.centres
      plane: plane.plane
      robot: session.robot
      hand_eye: handeye.hand_eye

  # The reference sphere: scan stripes measured with the calibration's laser plane.
  - id: scan_stripes
    kind: stripe
    inputs: {stripe: scan_images.image, calibration: refine.calibration}
  - id: cloud
    kind: cloud
    inputs: {centres: scan_stripes.centres, calibration: refine.calibration, robot: session.scan_robot}
  - id: sphere
    kind: sphere_fit
    inputs: {points: cloud.points, calibration: refine.calibration}

tables:
  calibrations: refine.calibration
  poses: refine.calibration
  spheres: sphere.sphere

parallelism:
  threads: 0          # 0: one per core
incremental:
  skip_unchanged: true

# Drift: `robocal drift configs/nightly.yaml` (and after every whole-archive `robocal run`)
# compares each night with the first five of its station and sensor, looks for steps and
# trends, and checks these tolerances (docs/drift.md).
drift:
  after_run: true
  baseline: {nights: 5}
  step: {window: 5, min_nights: 3, threshold: 6}
  trend: {min_nights: 10, threshold_z: 4}
  tolerances:
    plane_normal_angle_deg: 0.02     # the laser plane has tilted by more than 0.02°
    x_translation_distance_mm: 0.05  # the sensor has moved on the flange by more than 0.05 mm
    x_rotation_angle_deg: 0.02
    ps_mm: 0.02                      # the reference ball's diameter is off by more than 0.02 mm
  plots: true
