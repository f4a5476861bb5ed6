# The drone's companion computer: the Zenoh router and camera .. gateway. The router runs here, so
# stage-to-stage traffic stays on board (every stage is its client over loopback) and the ground
# station (profile `ground`) is one more client, over the radio link; the pipeline keeps running
# when that link drops.
# Secured: TLS with the vehicle's credentials of `nsl secure provision --router-host VEHICLE_ADDR`
# (its `vehicle/` part, under $NSL_SECRETS or ~/.config/nsl/secrets): one certificate per stage and
# the router's, the router's access control, MAVLink 2 signing.
#
# Runs as shipped on any machine: a simulated camera and a UDP autopilot port (SITL, MAVProxy).
# Each `vars` entry is set by `--set NAME=VALUE` or the environment variable NSL_NAME. Real hardware:
#   nsl stack up --profile edge --set camera=0 --set mavlink=/dev/ttyACM0,57600
# A missing camera or serial device is waited for (retried with back-off), not a crash loop.
# The hosted layout, pssg, reasoner and ranker in one process over one session (less resident
# memory, docs/RESULTS.md; its host identity has exactly those three stages' rights):
#   nsl stack up --profile edge --set hosts=pssg+reasoner+ranker
# Segmenter replicas (each frame to one of them), e.g. two pinned to cores 0 and 1; with 1 the
# segmenter here is a replica that a second board's `nsl stage run segmenter --replica` joins:
#   nsl stack up --profile edge --set replicas=2 --set cpus=0,1
name: edge
vehicle: uav0
mode: client
vars:
  vehicle_addr: 127.0.0.1           # this vehicle's address on the radio link; the ground connects to it
  port: 7447                        # the router's port
  camera: sim://sil/0               # a camera index (0), a video / image file or folder, or sim://SUITE/N
  fps: 5
  mavlink: udpout:127.0.0.1:14550   # the autopilot: /dev/ttyACM0,57600 (serial), tcp:HOST:PORT, udpout:HOST:PORT
  hosts: ""                         # stages sharing a process, e.g. pssg+reasoner+ranker ("": one process each)
  replicas: ""                      # segmenter replicas, e.g. 2 ("": one plain segmenter)
  cpus: ""                          # the segmenter's cores, one per replica, e.g. 0,1 ("": not pinned)
# What the on-board stages connect to: the router on this machine, over loopback.
router: "tls/127.0.0.1:${port}"
# What the router listens on: loopback for the stages, the radio address for the ground station.
router_listen: ["tls/127.0.0.1:${port}", "tls/${vehicle_addr}:${port}"]
secrets: vehicle
# Groups of stages that run in one process (`nsl stage host`), from the variable above.
hosts: "${hosts}"
stages:
  router: {}
  segmenter: {replicas: "${replicas}", cpus: "${cpus}"}
  pssg: {}
  reasoner: {}
  ranker: {}
  gateway: {args: ["--mavlink", "${mavlink}"]}
  camera: {args: ["--source", "${camera}", "--fps", "${fps}", "--loop"]}
