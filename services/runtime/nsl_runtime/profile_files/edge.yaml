# The drone's companion computer: camera .. gateway, as clients of a Zenoh router.
# Point `router` at the router (on the drone itself, or on the ground laptop over the radio link).
# Secured: TLS with this vehicle's certificates from `nsl secure provision` (the `vehicle/` part of
# its output, under $NSL_SECRETS or ~/.config/nsl/secrets), MAVLink 2 signing with its key.
name: edge
vehicle: uav0
mode: client
router: "tls/127.0.0.1:7447"
secrets: vehicle
stages:
  segmenter: {}
  pssg: {}
  reasoner: {}
  ranker: {}
  gateway: {args: ["--mavlink", "/dev/ttyACM0,57600"]}
  camera: {args: ["--source", "0", "--fps", "5"]}
