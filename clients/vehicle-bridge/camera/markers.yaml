# Which AprilTag is what (see api/camera.md). Sizes are the side of the black square
# (m), heights the marker plane above the ground (m), offsets the marker's pose on its
# carrier (x forward, y left, m; yaw of the tag's top edge from the carrier's forward,
# rad). The default of `vehicle-bridge --sim --camera render`.
family: tag36h11
size: 0.16
pursuer:
  - {id: 0, height: 0.12, offset: {x: 0.0, y: 0.0, yaw: 0.0}}
target:
  - {id: 1, height: 0.1}
obstacles:
  - name: disc
    markers: [{id: 10, height: 0.3}]
    radius: 0.35
  - name: square
    corners: [{id: 20}, {id: 21}, {id: 22}, {id: 23}]
    buffer: 0.1
  - name: cart
    markers: [{id: 30, height: 0.4, offset: {x: 0.1, y: 0.0, yaw: 0.0}}]
    polygon: [[-0.3, -0.2], [0.3, -0.2], [0.3, 0.2], [-0.3, 0.2]]
    moving: true
