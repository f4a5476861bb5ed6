# Every stage on one machine, as peers over loopback. No router: each stage listens on its own
# port and connects to the others (multicast scouting is off; it does not work on loopback).
# Plain Zenoh on loopback, no credentials: for one machine only (docs/SECURITY.md).
# `--set camera=0` (or NSL_CAMERA=0) for a real camera, `--set mavlink=...` for another autopilot port.
name: all
vehicle: uav0
mode: peer
vars:
  camera: sim://sil/0
  fps: 2
  mavlink: udpout:127.0.0.1:14550
stages:
  segmenter: {listen: "tcp/127.0.0.1:7451"}
  pssg:      {listen: "tcp/127.0.0.1:7452"}
  reasoner:  {listen: "tcp/127.0.0.1:7453"}
  ranker:    {listen: "tcp/127.0.0.1:7454"}
  gateway:   {listen: "tcp/127.0.0.1:7455", args: ["--mavlink", "${mavlink}"]}
  camera:    {listen: "tcp/127.0.0.1:7450", args: ["--source", "${camera}", "--fps", "${fps}", "--loop"]}
  # One machine, no radio link: the ground sees every stream (--raw), not only the light downlink set.
  ground:    {listen: "tcp/127.0.0.1:7456", args: ["--headless", "--raw"]}
