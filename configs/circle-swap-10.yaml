# Ten UAVs on static pads on a circle of radius 4 m, each landing on the opposite pad: every path
# crosses the centre at once. One law for every vehicle whose velocity loop is a first-order lag of
# up to 1 s (docs/lag-class.md): simulate it --dynamics kinematic or quadrotor (sim.kv 1 to 4).
name: circle-swap-10
control:
  barrier: {order: 2, landing_shape: bowl, clearance_m: 1.0, cone_radius_m: 1.5}
  vehicle_class: {tau_max_s: 1.0}
sim:
  dynamics: quadrotor
  start_time_s: 0.0
  duration_s: 30.0
ugvs:
  - {id: 1, start: [4.0000, 0.0000, 0.1]}
  - {id: 2, start: [3.2361, 2.3511, 0.1]}
  - {id: 3, start: [1.2361, 3.8042, 0.1]}
  - {id: 4, start: [-1.2361, 3.8042, 0.1]}
  - {id: 5, start: [-3.2361, 2.3511, 0.1]}
  - {id: 6, start: [-4.0000, 0.0000, 0.1]}
  - {id: 7, start: [-3.2361, -2.3511, 0.1]}
  - {id: 8, start: [-1.2361, -3.8042, 0.1]}
  - {id: 9, start: [1.2361, -3.8042, 0.1]}
  - {id: 10, start: [3.2361, -2.3511, 0.1]}
uavs:
  - {id: 1, target_ugv: 6, start_on_ugv: 1, radius_m: 0.25, tau_s: [0.8, 0.5]}
  - {id: 2, target_ugv: 7, start_on_ugv: 2, radius_m: 0.25, tau_s: [0.8, 0.5]}
  - {id: 3, target_ugv: 8, start_on_ugv: 3, radius_m: 0.25, tau_s: [0.8, 0.5]}
  - {id: 4, target_ugv: 9, start_on_ugv: 4, radius_m: 0.25, tau_s: [0.8, 0.5]}
  - {id: 5, target_ugv: 10, start_on_ugv: 5, radius_m: 0.25, tau_s: [0.8, 0.5]}
  - {id: 6, target_ugv: 1, start_on_ugv: 6, radius_m: 0.25, tau_s: [0.8, 0.5]}
  - {id: 7, target_ugv: 2, start_on_ugv: 7, radius_m: 0.25, tau_s: [0.8, 0.5]}
  - {id: 8, target_ugv: 3, start_on_ugv: 8, radius_m: 0.25, tau_s: [0.8, 0.5]}
  - {id: 9, target_ugv: 4, start_on_ugv: 9, radius_m: 0.25, tau_s: [0.8, 0.5]}
  - {id: 10, target_ugv: 5, start_on_ugv: 10, radius_m: 0.25, tau_s: [0.8, 0.5]}
