# yaml-language-server: $schema=../mission.schema.json
# The paper's scenario with AUV3's solver failing every step for 2 s from t = 30 s, as the
# formation changes: each failed step applies the previous plan, shifted (Algorithm 1's
# fallback), and the safety filter still guards the input.
extends: ../paper.yaml
name: fault-solver-failure
controller: {solver: rti}
faults:
  - {kind: solver-fail, agent: auv3, at_s: 30, duration_s: 2}
