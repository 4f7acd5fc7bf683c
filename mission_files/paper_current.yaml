# yaml-language-server: $schema=mission.schema.json
# The paper's Results section (Nguyen et al., "Real-Time Reconfiguration and Connectivity
# Maintenance for AUVs Network Under External Disturbances using DNMPC"), exactly:
# reference, initial poses, Table 1's four formation segments, two static obstacles and one
# moving obstacle; plus an ocean current of 0.30 m/s mean with Gauss-Markov variation.
version: 1
name: paper_current
duration_s: 110
seed: 1

team:
  - id: auv1
    initial_pose: [-3, -3, -3, 0, 0, 0]
  - id: auv2
    leader: auv1
    initial_pose: [0, 0, 0, 0, 0, 0]
  - id: auv3
    leader: auv2
    initial_pose: [0, -7, 1, 0, 0, 0]

# ξ_r = [0.7t − 3, −3, 2, 0, 0, 0] for 0-70 s, then [0.5t + 11.3, −3, 0.5t − 32.7, 0, 0, 0] to 110 s.
reference:
  - start_s: 0
    end_s: 70
    pose: {a: [-3, -3, 2, 0, 0, 0], b: [0.7, 0, 0, 0, 0, 0]}
  - start_s: 70
    end_s: 110
    pose: {a: [11.3, -3, -32.7, 0, 0, 0], b: [0.5, 0, 0.5, 0, 0, 0]}

# Table 1: A_i(t) = a + b·t, the offset of AUV i from its leader (NED position, Euler angles).
formation:
  - start_s: 0
    end_s: 30
    vectors:
      auv2: {a: [0, 1, 4, 0, 0, 0]}
      auv3: {a: [0, -2, 0, 0, 0, 0]}
  - start_s: 30
    end_s: 70
    vectors:
      auv2: {a: [-5, 0, 0, 0, 0, 0]}
      auv3: {a: [-5, 0, 0, 0, 0, 0]}
  - start_s: 70
    end_s: 90
    vectors:
      auv2: {a: [39.7, -5, 0, 0, 0, 5.5], b: [-0.56, 0.07, 0, 0, 0, -0.08]}
      auv3: {a: [0, 9.9, 0, 0, 0, -11], b: [0, -0.14, 0, 0, 0, 0.16]}
  - start_s: 90
    end_s: 110
    vectors:
      auv2: {a: [39.7, -5, 0, 0, -10.5, 0], b: [-0.56, 0.07, 0, 0, 0.1, 0]}
      auv3: {a: [0, 9.9, 0, 0, -10.5, 0], b: [0, -0.14, 0, 0, 0.1, 0]}

obstacles:
  - {position: [25, -3, 2], radius: 1.0}
  - {position: [55, -3, 10], radius: 2.0}
  - {position: [70, -4, 4], velocity: [-0.33, 0, 0], radius: 0.5}

communication_range_m: 20
sensing_range_m: 15

# The paper assumes each follower knows its leader's state at the same instant. Sound takes
# d / 1500 m/s to arrive (≤ 13 ms within d_c), the physical minimum: in lockstep a follower at
# step k acts on its leader's state of step k − 1, predicted forward. `preset: ideal` gives the
# paper's instant link; `modem` a realistic acoustic modem (link_emulator/settings.py).
link:
  preset: propagation

# 0.30 m/s mean (0.24 N, 0.18 E), each NED component varying with σ = 0.05 m/s, T = 30 s.
current:
  velocity_ned: [0.24, 0.18, 0.0]
  gauss_markov: {std_m_s: 0.05, time_constant_s: 30}
