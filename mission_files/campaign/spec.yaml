# The generator spec of the documented campaign (`make campaign`; docs/campaign.md). Every range
# is [low, high], inclusive; each field is described in swarm/campaign/spec.py. Missions are
# ordinary mission files: `swarm generate mission_files/campaign/spec.yaml --seed 0 --count 200 --out DIR`.
version: 1
name: gen
duration_s: [40, 60]        # mission length [s]
settle_s: 15                # steady RMS judged from then on [s]
link_preset: propagation    # as the shipped missions

team:
  vehicles: [2, 8]          # a chain auv1 → auv2 → … → auvN
  cruise_speed_m_s: 1.0     # the reference never asks more of the head
  communication_range_m: 20 # d_c [m]

reference:                  # AUV1's path, piece by piece
  kinds: {line: 1, turn: 1, helix: 1, depth_change: 1, speed_change: 1}
  piece_duration_s: [8, 20]
  speed_m_s: [0.3, 1.0]     # horizontal speed, up to the cruise speed
  turn_radius_m: [8, 30]    # turns and helices
  vertical_speed_m_s: [0.1, 0.3]  # helices and depth changes
  depth_m: [2, 30]          # the reference stays within this depth band
  chord_s: 2.0              # curves are flown as straight chords this long

formation:
  switches: [0, 3]          # switches after the first formation
  min_gap_s: 10
  settle_after_last_s: 25   # the last switch at least this long before the end
  separation_m: [3, 8]      # |A_i|, within d_c
  lateral_jitter: 0.3
  vertical_fraction: 0.2
  max_rotation_deg: 90      # a switch turns the formation's line by at most this
  beyond_d_c_probability: 0.2   # a switch asks one follower for more than d_c ...
  beyond_d_c_factor: [1.05, 1.5] # ... this multiple of d_c
  min_target_separation_m: 2.5

obstacles:
  count: [0, 4]
  kinds: {on_path: 1, crossing: 1, head_on: 1}
  radius_m: [0.3, 3.0]
  speed_m_s: [0.1, 0.5]     # moving ones
  encounter_s: [10, 50]     # when the head is due at the obstacle
  path_offset: 0.5
  start_clearance_m: 2.0
  gap_m: 3.0

current:
  probability: 0.7
  speed_m_s: [0.0, 0.5]     # mean, horizontal
  std_m_s: [0.01, 0.05]     # Gauss-Markov variation, each NED component
  time_constant_s: [10, 60]

initial:
  offset_m: [0, 3]          # start off the target by this much
  outside_d_c_probability: 0.15  # a follower starts out of range of its leader ...
  outside_d_c_factor: [1.05, 1.3] # ... at this multiple of d_c
  min_separation_m: 1.5
  yaw_deg: [0, 30]

max_draws: 200
