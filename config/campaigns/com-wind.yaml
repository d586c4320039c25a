# Finite-time sliding mode vs PID control (both loops) over the centre-of-mass height x random wind, 10 seeds a cell.
# flightstack campaign config/campaigns/com-wind.yaml            (local process pool, no server)
# flightstack campaign config/campaigns/com-wind.yaml --dask-local 2   (Dask LocalCluster; same records)
# flightstack campaign config/campaigns/com-wind.yaml --scheduler tcp://HOST:8786   (a Dask cluster)
name: com-wind
base: ../quad.yaml
mission: hover               # take off to 1 m, hold 10 s, land
set:
  sim.disturbance.random_force_period_s: 0.05
sweep:
  list:   # the controller kind in both loops (PID attitude under the finite-time position loop does not hover)
    - {control.attitude.controller: ftsmc, control.position.controller: ftsmc}
    - {control.attitude.controller: pid, control.position.controller: pid}
  grid:
    sim.plant.com_roll_z: [0.0, 6.0, 12.28]            # the centre-of-mass coefficient (Table 1's high CoM: 12.28)
    sim.disturbance.random_force_max_n: [0.0, 3.0, 6.0]  # random horizontal force, redrawn every 50 ms
seeds: 10
worst_by: track_hold_mean_m
worst_n: 2
