# yaml-language-server: $schema=../mission.schema.json
# The paper's scenario with the acoustic link between AUV1 and AUV2 cut for 15 s from t = 60 s
# (the link emulator drops every message either way). AUV2 predicts AUV1 from its last message,
# holds position once that message is older than controller.leader_timeout_s, and rejoins when
# messages come back; AUV3 follows AUV2 throughout.
extends: ../paper.yaml
name: fault-link-outage
controller: {solver: rti}
faults:
  - {kind: link-down, link: [auv1, auv2], at_s: 60, duration_s: 15}
