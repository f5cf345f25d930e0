# Scenario 1 of the paper (static UGVs). UAV 1 starts on UGV 3, UAV 2 on UGV 1, UAV 3 on
# UGV 2; each must land on the UGV with its own number. Controller on at t = 0.
name: scenario1-px4
control:
  rate_hz: 50
  kp: 2.0
  sigma_mps: 2.0
  # clearance_m: a UAV transits at least this high above its pad (m); PX4's altitude estimate over GPS
  # may be 0.8 m off, so 1.5 m keeps the true height above 0.2 m with margin.
  # tau_fast_ratio: PX4's velocity loop starts faster than the unit-gain tau_s below says
  # (genuine PX4's recorded steps: 0.28-0.53 of it; safeland identify --mavlink prints it)
  barrier: {order: 2, landing_shape: bowl, clearance_m: 1.5, cone_radius_m: 1.5, rho_l: 10.0, rho_s: 10.0, k1: 3.0, k2: 3.0,
            tau_fast_ratio: 0.28}
sim:
  dynamics: quadrotor
  velocity_loop: paper
  kv: 2.0
  attitude: {k_r: [4.0, 4.0, 0.2], k_w: [0.4, 0.4, 0.08]}   # 20 rad/s roll/pitch, as a PX4 multicopter
  start_time_s: 0.0
  duration_s: 20.0
ugvs:
  - {id: 1, start: [-2.0, 2.0, 0.1]}
  - {id: 2, start: [0.0, 0.0, 0.1]}
  - {id: 3, start: [2.0, -2.0, 0.1]}
# tau_s [horizontal, vertical] (s): identified against PX4-like vehicles over MAVLink
# (safeland identify CONFIG --mavlink against safeland sim: unit-gain first-order fits 1.48 s and 0.33 s),
# the lag the supervisor's order-2 law assumes. Same scenario as scenario1.yaml otherwise.
# positioning external_vision: the paper flew under motion capture (pads 2 m apart need centimetre positions)
uavs:
  - {id: 1, target_ugv: 1, start_on_ugv: 3, radius_m: 0.25, tau_s: [1.5, 0.35], positioning: external_vision}
  - {id: 2, target_ugv: 2, start_on_ugv: 1, radius_m: 0.25, tau_s: [1.5, 0.35], positioning: external_vision}
  - {id: 3, target_ugv: 3, start_on_ugv: 2, radius_m: 0.25, tau_s: [1.5, 0.35], positioning: external_vision}
