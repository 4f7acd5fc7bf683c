# yaml-language-server: $schema=../mission.schema.json
# The paper's scenario with AUV2's computer frozen (SIGSTOP) for 3 s of wall time at t = 20 s,
# then continued. In lockstep the mission clock waits for it; in real time (--realtime) its
# steps are missed while it is stopped, the thrusters keep the last input, and AUV3 predicts it.
extends: ../paper.yaml
name: fault-agent2-frozen
controller: {solver: rti}
faults:
  - {kind: freeze, agent: auv2, at_s: 20, duration_s: 3}
