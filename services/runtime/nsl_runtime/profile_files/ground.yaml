# The operator's laptop: a Zenoh router the drone connects to, and the ground station.
# Secured: the router takes TLS clients with certificates of `nsl secure provision` only and
# applies its access control (the `ground/` part of its output). For a second machine, set both
# addresses to the laptop's address on the radio link, the one given to `provision --router-host`.
name: ground
vehicle: uav0
mode: client
router: "tls/127.0.0.1:7447"
router_listen: "tls/127.0.0.1:7447"
secrets: ground
stages:
  router: {}
  ground: {args: ["--spawn"]}
