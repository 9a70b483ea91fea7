# yaml-language-server: $schema=robocal-pipeline.schema.json
#
# A sensor on the bench, off the robot: the camera and the laser plane only (no hand–eye,
# no scan). Each view keeps its own board pose.
format: robocal-pipeline/1
archive: ${ROBOCAL_ARCHIVE:-../bench-archive}
out: ${ROBOCAL_OUT:-../bench-out}

stages:
  - {id: board, kind: decode, inputs: {path: session.board_images}}
  - {id: laser, kind: decode, inputs: {path: session.stripe_images}}
  - {id: detect, kind: circles, inputs: {image: board.image}}
  - {id: stripes, kind: stripe, inputs: {stripe: laser.image, board: board.image, views: detect.views}}
  - {id: intrinsics, kind: intrinsics, inputs: {views: detect.views}}
  - {id: extrinsics, kind: extrinsics, inputs: {camera: intrinsics.camera, views: detect.views}}
  - id: plane
    kind: laser_plane
    inputs: {camera: intrinsics.camera, views: detect.views, poses: extrinsics.poses, stripes: stripes.centres}
  - id: refine
    kind: joint_refine
    inputs: {views: detect.views, camera: intrinsics.camera, poses: extrinsics.poses, stripes: stripes.centres, plane: plane.plane}

tables:
  calibrations: refine.calibration
  poses: refine.calibration
