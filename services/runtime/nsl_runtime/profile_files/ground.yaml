# The operator's laptop: the ground station, a client of the vehicle's router (profile `edge`
# runs it on the drone, so only what the ground station subscribes to crosses the radio link).
# Secured: TLS with the ground's credentials of `nsl secure provision` (its `ground/` part): the
# router lets this identity read the vehicle's keys and write only missions and rule sets.
#
# On one machine it runs as shipped, next to `nsl stack up --profile edge`. On two machines set the
# one variable to the vehicle's address on the radio link, the one given to `provision --router-host`:
#   nsl stack up --profile ground --set vehicle_addr=10.0.0.5      (or NSL_VEHICLE_ADDR=10.0.0.5)
# The ground station starts in the Rerun viewer with a display, in the terminal view without one.
name: ground
vehicle: uav0
mode: client
vars:
  vehicle_addr: 127.0.0.1   # the vehicle's address on the radio link (its router listens there)
  port: 7447                # the vehicle router's port
# What the ground station connects to: the vehicle's router. Nothing listens on this machine.
router: "tls/${vehicle_addr}:${port}"
secrets: ground
stages:
  ground: {}
