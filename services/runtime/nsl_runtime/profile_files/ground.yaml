# The operator's laptop: a Zenoh router the drone connects to, and the ground station.
name: ground
vehicle: uav0
mode: client
router: "tcp/127.0.0.1:7447"
router_listen: "tcp/0.0.0.0:7447"
stages:
  router: {}
  ground: {args: ["--spawn"]}
