# Scenario 1 of the paper (static UGVs). UAV 1 starts on UGV 3, UAV 2 on UGV 1, UAV 3 on
# UGV 2; each must land on the UGV with its own number. Controller on at t = 0.
name: scenario1
control:
  rate_hz: 50
  kp: 2.0
  nominal_turn_deg: 0.0   # the paper's nominal command
  climb_band_m: 0.0
  sigma_mps: 2.0
  barrier: {order: 2, landing_shape: paper, alpha: 2.0, beta: 1.0, rho_l: 10.0, rho_s: 10.0, k1: 3.0, k2: 3.0}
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
# tau_s [horizontal, vertical] (s): the lag the order-2 law assumes; see the README (identify, and
# what a wrong tau costs) for why horizontal is 0.8 s and not the fitted 0.38 s + 0.1 s dead time.
# positioning external_vision: the paper flew under motion capture (pads 2 m apart need centimetre positions)
uavs:
  - {id: 1, target_ugv: 1, start_on_ugv: 3, radius_m: 0.25, tau_s: [0.8, 0.5], positioning: external_vision}
  - {id: 2, target_ugv: 2, start_on_ugv: 1, radius_m: 0.25, tau_s: [0.8, 0.5], positioning: external_vision}
  - {id: 3, target_ugv: 3, start_on_ugv: 2, radius_m: 0.25, tau_s: [0.8, 0.5], positioning: external_vision}
