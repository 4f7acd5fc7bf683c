# yaml-language-server: $schema=mission.schema.json
# Counterpart of the paper's SITL test (its Fig. 6): three BlueROV2s along a straight line from
# 0 to 150 m at varying speed, with three formation changes. The paper gives no more detail;
# what is chosen here:
# - the line runs north (x) at 5 m depth; speed 0.6 → 1.2 → 0.9 → 1.425 m/s in four segments,
#   reaching x = 150 m at t = 140 s;
# - formations: line abreast (3 m apart, east) → in-line trail (4 m behind) at 40 s →
#   echelon (3 m behind, 3 m east) at 80 s → vertical stack (2 m below) at 110 s;
# - no obstacles, no current; the link is an acoustic modem-like one (propagation delay only,
#   see link_emulator/settings.py), so `swarm run --realtime` sees real delays.
version: 1
name: sitl_line
duration_s: 140
seed: 7

team:
  - id: auv1
    initial_pose: [0, 0, 5, 0, 0, 0]
  - id: auv2
    leader: auv1
    initial_pose: [0, 3, 5, 0, 0, 0]
  - id: auv3
    leader: auv2
    initial_pose: [0, 6, 5, 0, 0, 0]

reference:
  - start_s: 0
    end_s: 30
    pose: {a: [0, 0, 5, 0, 0, 0], b: [0.6, 0, 0, 0, 0, 0]}      # x: 0 → 18 m
  - start_s: 30
    end_s: 70
    pose: {a: [-18, 0, 5, 0, 0, 0], b: [1.2, 0, 0, 0, 0, 0]}    # x: 18 → 66 m
  - start_s: 70
    end_s: 100
    pose: {a: [3, 0, 5, 0, 0, 0], b: [0.9, 0, 0, 0, 0, 0]}      # x: 66 → 93 m
  - start_s: 100
    end_s: 140
    pose: {a: [-49.5, 0, 5, 0, 0, 0], b: [1.425, 0, 0, 0, 0, 0]} # x: 93 → 150 m

formation:
  - start_s: 0
    end_s: 40
    vectors:
      auv2: {a: [0, 3, 0, 0, 0, 0]}
      auv3: {a: [0, 3, 0, 0, 0, 0]}
  - start_s: 40
    end_s: 80
    vectors:
      auv2: {a: [-4, 0, 0, 0, 0, 0]}
      auv3: {a: [-4, 0, 0, 0, 0, 0]}
  - start_s: 80
    end_s: 110
    vectors:
      auv2: {a: [-3, 3, 0, 0, 0, 0]}
      auv3: {a: [-3, 3, 0, 0, 0, 0]}
  - start_s: 110
    end_s: 140
    vectors:
      auv2: {a: [0, 0, 2, 0, 0, 0]}
      auv3: {a: [0, 0, 2, 0, 0, 0]}

communication_range_m: 20
link:
  preset: propagation

# The fast solver path: in real time a controller step must fit in the 0.1 s period with three
# vehicles sharing two cores, which the baseline IPOPT (~140 ms a solve) does not (README).
controller:
  solver: rti
