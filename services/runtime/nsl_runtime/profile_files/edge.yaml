# The drone's companion computer: camera .. gateway, as clients of a Zenoh router.
# Point `router` at the router (on the drone itself, or on the ground laptop over the radio link).
name: edge
vehicle: uav0
mode: client
router: "tcp/127.0.0.1:7447"
stages:
  segmenter: {}
  pssg: {}
  reasoner: {}
  ranker: {}
  gateway: {args: ["--mavlink", "/dev/ttyACM0,57600"]}
  camera: {args: ["--source", "0", "--fps", "5"]}
