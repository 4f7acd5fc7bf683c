# yaml-language-server: $schema=../mission.schema.json
# The paper's scenario with AUV2's computer lost at t = 40 s: its process is killed (SIGKILL).
# AUV3 then re-attaches to AUV1, the nearest live vehicle up the chain, with AUV2's formation
# vector composed into its own (it keeps its place in the formation), if it hears AUV1 within
# d_c; otherwise it holds position. Run with: swarm run mission_files/faults/agent2_killed.yaml
extends: ../paper.yaml
name: fault-agent2-killed
controller: {solver: rti}
faults:
  - {kind: kill, agent: auv2, at_s: 40}
