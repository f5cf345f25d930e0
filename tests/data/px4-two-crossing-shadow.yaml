# The shadow config of px4-two-crossing.tlog: its two PX4 vehicles (systems 4 and 5) as SafeLand
# UAVs, each to land on a pad (a UGV that does not move) at the other's home, so that their paths
# cross as the logged flight's did; the law of configs/scenario1-px4.yaml.
name: px4-two-crossing-shadow
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
control:
  barrier: {order: 2, tau_fast_ratio: 0.28}
ugvs:
  - {id: 1, start: [0.0, 0.0, 0.0]}
  - {id: 2, start: [4.0, 0.0, 0.0]}
uavs:
  - {id: 1, target_ugv: 2, start: [0.0, 0.0, 0.0], tau_s: [1.5, 0.35], mavlink: {system_id: 4}}
  - {id: 2, target_ugv: 1, start: [4.0, 0.0, 0.0], tau_s: [1.5, 0.35], mavlink: {system_id: 5}}
