# yaml-language-server: $schema=../mission.schema.json
# The paper's scenario with the base computer lost at t = 50 s: no command reaches AUV1 after it.
# Each command covers the next network.command_horizon_s = 10 s of reference, so AUV1 flies on
# to t = 59 s, the end of what it was last sent, and holds there; the followers keep formation
# on it. (The mission clock, which stands for physical time, goes on.)
extends: ../paper.yaml
name: fault-coordinator-loss
controller: {solver: rti}
faults:
  - {kind: drop-coordinator, at_s: 50}
