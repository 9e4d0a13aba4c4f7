# An overhead 1280×720 camera 3 m above (2.0, 1.2), image top facing +y, in the ROS
# camera_info layout (OpenCV's FileStorage layout is read too) plus the `mount`
# section. The default of `vehicle-bridge --sim --camera render`. See api/camera.md.
image_width: 1280
image_height: 720
camera_name: overhead
camera_matrix:
  rows: 3
  cols: 3
  data: [640.0, 0.0, 641.5, 0.0, 640.0, 358.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.21, 0.045, 0.0006, -0.0004, -0.003]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [640.0, 0.0, 641.5, 0.0, 0.0, 640.0, 358.5, 0.0, 0.0, 0.0, 1.0, 0.0]
# Where the camera hangs (m, rad): ground position under the optical centre, height,
# tilt below the horizontal (π/2: straight down) and pan (CCW from +x).
mount:
  x: 2.0
  y: 1.2
  height: 3.0
  tilt: 1.5707963267948966
  pan: 1.5707963267948966
