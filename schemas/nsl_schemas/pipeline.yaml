# The NeuroSymLand dataflow: the one definition of the pipeline (docs/DESIGN.md#deployment).
#
# Read through `nsl_schemas.dataflow` by the supervisor and the deployment profiles (what to start,
# in which order, with which command), `nsl_schemas.keys.STAGES`, the ranker's and the gateway's
# liveliness requirements, the in-process pipeline, the benchmarks and the CLI's defaults.
# `nsl stack show` prints it with the keys resolved. This file ships inside nsl-schemas;
# deploy/pipeline.yaml is a link to it.
#
# Keys are names of `nsl_schemas.keys.Keys` attributes (`frame` is nsl/{vehicle}/camera/frame), so
# the key expressions themselves stay in keys.py.
version: 1

# How a process is started: "{python}" is the running interpreter, then each entry's `run` words
# and its arguments (the profile's, then the caller's).
launcher: ["{python}", "-m", "nsl_cli.main"]

# The stages in dataflow order. Each reads at most one `input` key through a queue of `queue`
# messages (newest kept: a stage always works on the latest frame), publishes its `outputs`, may
# `read` other keys on the side (callbacks, not queued), and acts only while every stage in
# `requires` holds its liveliness token. `inprocess: true` marks the stage cores that
# nsl_pipeline.Pipeline composes in one process.
stages:
  - name: camera
    run: [stage, run, camera]
    outputs: [frame]
    reads: [telemetry, proposal]
  - name: segmenter
    run: [stage, run, segmenter]
    input: frame
    queue: 1
    outputs: [labels]
    inprocess: true
  - name: pssg
    run: [stage, run, pssg]
    input: labels
    queue: 1
    outputs: [graph]
    inprocess: true
  - name: reasoner
    run: [stage, run, reasoner]
    input: graph
    queue: 1
    outputs: [assessment]
    inprocess: true
  - name: ranker
    run: [stage, run, ranker]
    input: assessment
    queue: 1
    outputs: [proposal]
    reads: [mission]
    requires: [segmenter, pssg, reasoner]
    inprocess: true
  - name: gateway
    run: [stage, run, gateway]
    outputs: [gateway_status, telemetry]
    reads: [proposal]
    requires: [camera, segmenter, pssg, reasoner, ranker]

# Processes beside the dataflow, started before every stage, in this order. The stages then start
# downstream first (gateway .. camera), so every subscriber exists before the camera sends.
processes:
  - name: router
    run: [stack, router]
  - name: ground
    run: [ground, view]
