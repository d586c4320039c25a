# flightstack — the paper's quadrotor (Table 1) flown with the paper's gains (Table 2).
#
# Units are SI unless the key says otherwise (_deg, _us, _hz, _dps, _g); degrees are converted to radians once,
# by the loader. Frames: world NWU (x north/forward, y west/left, z up), body FLU. Quaternions (w, x, y, z).
# "ASSUMPTION" marks every constant the paper does not give; each is kept consistent with the ratios of Table 1.
# Check a file with:  flightstack check-config config/quad.yaml [overlay.yaml ...]  (it also loads the parameter
# overlay mavlink.params_overlay if a ground station saved one, as `run` and `sitl` do). Every number has a range:
# see the class docstrings in flightstack/config/schema.py.

vehicle:
  name: paper-quad
  mass_kg: 1.2                     # Table 1
  gravity_mps2: 9.81
  # Table 1: L/Ixx = L/Iyy = 5.07 m·rad/(N·s²) with L = 0.275 m (550 mm diameter) -> Ixx = Iyy = 0.275/5.07.
  # Izz ASSUMPTION: Ixx + Iyy (perpendicular-axis theorem for a flat frame).
  inertia_kgm2: [0.054241, 0.054241, 0.108481]
  # Table 1: C/Izz = 2.34 rad/(N·s²) -> reaction torque per newton of thrust C = 2.34 * Izz (m). Because Izz is an
  # assumption, C is derived from it so that the ratio the controller sees is the paper's.
  yaw_moment_m: 0.253846
  thrust_max_n: 5.4                # Table 1: F_i in [0, 5.4] N
  # Linear drag per unit mass of (2): K1..K3 (translational, 1/s) ASSUMPTION; K4..K6 ≈ 0 (Table 1).
  drag_per_s: [0.25, 0.25, 0.25, 0.0, 0.0, 0.0]
  # Plus layout with arm L = 0.275 m, so every non-zero entry of the roll and pitch rows of Λ (3a) is ±L/I = ±5.07.
  # spin: ccw = rotor turns counter-clockwise seen from above. channel: PCA9685 output.
  motors:
    - {position_m: [0.275, 0.0], spin: ccw, channel: 0}    # front
    - {position_m: [0.0, 0.275], spin: cw, channel: 1}     # left
    - {position_m: [-0.275, 0.0], spin: ccw, channel: 2}   # back
    - {position_m: [0.0, -0.275], spin: cw, channel: 3}    # right
  # Table 1: the centre of mass above the centre of rotation, as m g h / I (rad/s²): roll h_z, roll h_y, pitch h_z,
  # pitch h_x. The world flies the same offsets (sim.plant.com_*); the stack uses them only for the reach-time
  # bound (15) of the sliding-variable failsafe (its delta and the reaching condition (21)).
  com_torque_rads2: [12.28, -0.35, 12.56, -0.16]

output:
  # ESC pulse widths. The thrust curve is ArduPilot's MOT_THST_EXPO model: T = Fmax((1-e)a + e a²),
  # a = (pulse - pulse_min)/(pulse_max - pulse_min). ASSUMPTION: expo 0.65 (ArduPilot's default), 1100–1900 µs.
  # SAFETY: pulse_min_us 900–1400, pulse_max_us 1600–2100 (at least 400 apart); the disarmed pulse at most
  # pulse_min_us and below the hard limit of 1100 µs that no setting lifts (ESCs arm below ~1100 µs).
  pulse_min_us: 1100.0             # slowest spinning pulse when armed
  pulse_max_us: 1900.0
  disarmed_pulse_us: 1000.0        # written whenever the vehicle is not armed
  thrust_expo: 0.65
  pwm_rate_hz: 400.0               # PCA9685 frame rate (prescale 14 -> 406.9 Hz at 25 MHz)

loops:
  attitude_hz: 200.0               # paper, section IV
  position_hz: 120.0               # paper, section IV (mocap rate)

control:
  attitude:
    controller: ftsmc              # ftsmc (the paper's finite-time SMC) | pid (Fig. 3, (24)) | asmc
    derivative_cutoff_hz: 30.0     # filtered s_dot for the K_D term of (18) ASSUMPTION
    # Order of the s_dot low-pass (1 or 2; both loops; control/filters.py). ASSUMPTION. The output noise of a windless
    # high-CoM hover (finite-time in both loops, seed 1, mean motor pulse std) comes from the mocap position noise
    # through the position loop and the attitude loop's differenced setpoint (position s_dot differenced): order 1
    # 14.8 us, order 2 at the same cutoffs 9.3 us, with the step, sine, gust and circle figures within 1 % (README,
    # "Reproducing the paper").
    derivative_filter_order: 2
    # Where the finite-time s_dot comes from: difference (the filtered difference of s) | rate (the setpoint's
    # acceleration x_ddot_d less the differenced measured rate, plus a p'(eps) eps_dot: the setpoint, a 120 Hz
    # staircase, is not differenced). Measured (README, "Reproducing the paper"; windless high-CoM hover, 5 seeds):
    # rate 5.23 +- 0.14 us motor pulse std against difference's 6.47 +- 0.12, but true roll/pitch std 0.14 / 0.16
    # deg against 0.10 / 0.12 and the position step and gust 2-3 % slower: a trade, not shipped.
    sdot_source: difference
    torque_limit_nm: 1.2           # Table 1 / section IV-B: control-torque limit (roll, pitch)
    yaw_torque_limit_nm: 0.6       # ASSUMPTION
    # Each controller's gains under its own key; `controller` selects the one flown.
    ftsmc:                         # Table 2, F-time: K_P1 (a), alpha (b), K_P2 (d), K_I (c), K_D, beta (e);
      # band B of (4a) in rad
      roll:  {kp1: 6.0, alpha: 1.0, kp2: 10.0, ki: 0.5, kd: 0.2, beta: 0.9, band: 0.0}
      pitch: {kp1: 6.0, alpha: 1.0, kp2: 10.0, ki: 0.5, kd: 0.2, beta: 0.9, band: 0.0}
      yaw:   {kp1: 6.0, alpha: 1.0, kp2: 10.0, ki: 0.5, kd: 0.2, beta: 0.9, band: 0.0}
    pid:                           # Table 2, PID
      roll:  {kp1: 3.0, kp2: 9.5, ki: 3.7, kd: 0.0}
      pitch: {kp1: 3.0, kp2: 9.5, ki: 3.7, kd: 0.0}
      yaw:   {kp1: 3.0, kp2: 9.5, ki: 3.7, kd: 0.0}
    asmc:                          # not in Table 2: chosen for the PID's nominal transient (ASSUMPTION):
      # 30 deg settles in 0.78 s on the decoupled model, like the PID's 0.78 s (Table 3)
      roll:  {lam: 6.0, eta: 9.0, k0: 0.5, gamma: 5.0, phi: 0.5}
      pitch: {lam: 6.0, eta: 9.0, k0: 0.5, gamma: 5.0, phi: 0.5}
      yaw:   {lam: 6.0, eta: 9.0, k0: 0.5, gamma: 5.0, phi: 0.5}
  position:
    controller: ftsmc
    derivative_cutoff_hz: 10.0     # ASSUMPTION
    derivative_filter_order: 2     # as control.attitude.derivative_filter_order
    # Where the finite-time s_dot comes from: accel (s_dot = x_ddot_d - a + a p'(eps) eps_dot with a the measured
    # world acceleration, the accelerometer's specific force rotated by the attitude estimate less g, averaged
    # over the IMU samples of the position tick; the same low-pass) | difference (the filtered difference of s,
    # i.e. of the velocity estimate, which each 120 Hz mocap correction kicks by beta x the 0.5 mm noise). The
    # accelerometer feels the disturbance (wind, gust, CoM), so unlike a model-based s_dot the rejection is kept.
    # Below 0.1 Hz s_dot is the difference's (an accelerometer bias adds no offset). Windless high-CoM hover, 5
    # seeds: motor pulse std 6.47 +- 0.12 us against 9.48 +- 0.22; position step 3.29 -> 3.18 s; gust, circle, sine
    # unchanged (README). With the IMU not trusted (no accelerometer) the loop falls back to difference.
    sdot_source: accel
    max_tilt_deg: 30.0             # ASSUMPTION
    accel_limit_mps2: 6.0          # per-axis limit on the virtual controls u_x, u_y, u_z ASSUMPTION
    u1_min_mps2: 2.0               # collective thrust per unit mass, ASSUMPTION
    u1_max_mps2: 16.0              # < 4 * 5.4 N / 1.2 kg = 18 m/s², keeps attitude headroom
    ftsmc:                         # Table 2, F-time
      # band B of (4a) in m (not in the paper, ASSUMPTION; a wider band slows the approach: on the decoupled
      # model B = 0.05 m settles a 0.5 m step in 3.25 s, B = 0.2 m in 3.6 s as in Table 3).
      # reach_band B_s of the reaching law in m/s (not in the paper, ASSUMPTION): |s|^0.7 has an infinite slope at
      # s = 0, which behind the inner loop's lag kept a windless hover shaking at 1.2 Hz (true roll std 0.61 deg,
      # pitch 1.09 deg, seed 1, high CoM). Sweep (hover roll / pitch std deg, motor pulse std us): B_s = 0: 0.61 /
      # 1.09, 21.1; 0.02: 0.39 / 0.91, 19.7; 0.05: 0.19 / 0.11, 16.0; 0.1: 0.12 / 0.08, 14.9; 0.2: 0.08 / 0.07,
      # 14.0; 0.5: 0.06 / 0.06, 13.1; beta = 1 (linear law): 0.05 / 0.05, 12.3. 0.1 is shipped: the step, wind,
      # gust and circle figures are within 3 % of B_s = 0's (README, "Reproducing the paper").
      x: {kp1: 0.8, alpha: 0.8, kp2: 4.0, ki: 0.1, kd: 0.4, beta: 0.7, band: 0.05, reach_band: 0.1}
      y: {kp1: 0.8, alpha: 0.8, kp2: 4.0, ki: 0.1, kd: 0.4, beta: 0.7, band: 0.05, reach_band: 0.1}
      z: {kp1: 0.8, alpha: 0.8, kp2: 4.0, ki: 0.1, kd: 0.4, beta: 0.7, band: 0.05, reach_band: 0.1}
    pid:                           # Table 2, PID
      x: {kp1: 0.8, kp2: 4.0, ki: 0.1, kd: 0.4}
      y: {kp1: 0.8, kp2: 4.0, ki: 0.1, kd: 0.4}
      z: {kp1: 0.8, kp2: 4.0, ki: 0.1, kd: 0.4}
    asmc:                          # ASSUMPTION: a 0.5 m step settles in 3.75 s on the decoupled model
      x: {lam: 1.2, eta: 2.5, k0: 0.05, gamma: 0.1, phi: 0.3}
      y: {lam: 1.2, eta: 2.5, k0: 0.05, gamma: 0.1, phi: 0.3}
      z: {lam: 1.2, eta: 2.5, k0: 0.05, gamma: 0.1, phi: 0.3}

estimator:
  # While a trusted pose is fresh the whole mocap attitude corrects the gyro (as PX4's external-vision attitude
  # fusion): tilt at mocap_tilt_gain, heading at mocap_yaw_gain, the pose carried forward over mocap_latency_s
  # with the gyro history. Without mocap the accelerometer corrects the tilt at kp, weighted down as | |a| - g |
  # approaches the gate and as the body rate exceeds accel_rate_ref_rads (flightstack/estimate/attitude.py).
  kp: 1.0                          # accelerometer gain at rest (1/s) ASSUMPTION (IMU-only sweep: tests/test_estimator_stream.py)
  ki: 0.2                          # gyro-bias integral gain (1/s^2): bias pole ki/kp = 0.2 /s ASSUMPTION (sweep: same test)
  accel_gate_frac: 0.15            # use the accelerometer only while | |a| - g | <= 15 % of g
  accel_rate_ref_rads: 3.0         # its weight is halved at this body rate ASSUMPTION
  mocap_tilt_gain: 5.0             # tilt correction towards the mocap attitude (1/s) ASSUMPTION
  mocap_yaw_gain: 0.5              # heading correction towards the mocap attitude (1/s)
  # Capture to arrival of a pose (PX4's EKF2_EV_DELAY). The stack also measures it against the gyro in flight
  # (flightstack/estimate/latency.py); once three estimates agree and the measurement (plus the gyro's own delay)
  # differs from this value by more than 5 ms, the fusion and the compensating observer fly on the measurement
  # (the flight summary says which).
  mocap_latency_s: 0.004
  # A multirotor's accelerometer reads thrust, not gravity: in a turn it points away from "down". While poses
  # are fresh, the linear acceleration (derivative of the mocap velocity, low-passed here) is removed from the
  # accelerometer before the tilt correction.
  mocap_accel_cutoff_hz: 4.0
  # Velocity for the position loop: mocap position fused with the accelerometer (flightstack/estimate/velocity.py);
  # below this bandwidth the velocity follows mocap, above it the accelerometer. Bandwidth, damping ratio and the
  # accelerometer-bias state (world frame; error poles (w, zeta) and a real one at 1/tau; 0 = no bias state)
  # chosen by the observer's own accuracy on the true state (`python -m sim.experiments.velocity_sweep`, README
  # "Reproducing the paper"): over 8 manoeuvres x 5 seeds, the smallest worst ratio of the RMS velocity error to
  # the manoeuvre's best point of the sweep (1-3 Hz, zeta 0.7-1.4, tau 0 / 2 / 5 s): 2 Hz, 0.7, tau 2 s (1.20,
  # the gust's; 2.5 Hz, 0.7 without a bias state, the earlier setting: 4.72, its bias case). The bias state takes
  # the 2 zeta b / w offset of an accelerometer bias off the velocity, which lets the bandwidth come down towards
  # what mocap noise alone wants (the Kalman design from these noise levels: 1.4 Hz, 0.69). Swept again with the
  # chip filtering at 1 kHz and the observer's lag rule (accel_dlpf_cfg 3, below; 1-3 Hz, 0.7, tau 2 s): 2 Hz
  # again (1.10, now the bias case's; the random wind 27.5 mm/s, no longer the case that wants a high bandwidth).
  velocity_bandwidth_hz: 2.0
  velocity_damping: 0.7
  # The bias state's time constant (0 = none, the second-order observer) and its bound per axis, so that a glitch
  # cannot wind it up (1 m/s^2 [world, per axis]: five times the sweep's 0.2 m/s^2 bias case).
  velocity_bias_tau_s: 2.0
  velocity_bias_max_mps2: 1.0
  mocap_rate_cutoff_hz: 15.0       # mocap-attitude fallback without the IMU: differenced rates low-passed here
  mocap_gyro_bias_tau_s: 0.3       # ... with the IMU: the gyro less a bias learned against mocap (this tau)
  mocap_delay_compensation: false  # true: a pose corrects the velocity observer against its state at capture time
  mocap_attitude_gate_deg: 10.0    # a pose this far from the estimate's attitude is not fused (a lone outlier frame)
  # true: the observer integrates the accelerometer as the output of its first-order low-pass (imu.accel_dlpf_cfg),
  # the integral of the force being that of the samples (trapezoid) plus tau times their change, tau = 1/(2 pi f)
  velocity_accel_lag_compensation: true

imu:                               # MPU-9250 on I2C (0x68 with AD0 low, 0x69 high)
  bus: 1
  address: 0x68
  dlpf_cfg: 2                      # 92 Hz gyro / 99 Hz accel, the lowest-delay setting that anti-aliases 200 Hz
  # Accelerometer A_DLPF_CFG: 3 = 44.8 Hz (tau 3.55 ms; datasheet delay 4.88 ms), filtered at the chip's 1 kHz: the
  # 200 Hz samples then integrate a force that steps between them (the observer compensates tau)
  accel_dlpf_cfg: 3
  gyro_fs_dps: 2000
  accel_fs_g: 16
  mounting_rpy_deg: [0.0, 0.0, 0.0]  # sensor axes relative to the body FLU frame (ZYX roll, pitch, yaw)
  recheck_period_s: 5.0            # re-read the configuration registers this often
  calibration_samples: 400         # gyro-bias calibration at rest (2 s at 200 Hz)
  max_gyro_step_rads: 10.0         # a sample this far from the last one used is a glitch (I2C has no checksum)
  max_accel_step_mps2: 80.0        # ... for the accelerometer (8 g); flightstack/sense/imu.py

pwm:                               # PCA9685 (0x40 with A5..A0 low); internal oscillator 25 MHz nominal
  bus: 1
  address: 0x40
  oscillator_hz: 25000000.0        # calibrate: the internal oscillator is off by a few per cent

mocap:                             # poses as MAVLink ATT_POS_MOCAP / VISION_POSITION_ESTIMATE over UDP
  port: 14580
  bind_address: 127.0.0.1          # 0.0.0.0 on the Pi to hear a bridge on the lab network
  allowlist: [127.0.0.1]
  axes: ned                        # the convention the bridge sends: ned (MAVLink) | nwu | yup (Motive default)
  velocity_cutoff_hz: 20.0
  timeout_s: 0.25                  # pose older than this: not fresh
  source: mavlink                  # mavlink (a bridge) | natnet (OptiTrack Motive directly; set axes: yup, the port below)
  natnet:
    server_address: 127.0.0.1      # Motive's host (also in the allowlist)
    command_port: 1510
    multicast: false               # unicast: the choice on Wi-Fi
    multicast_group: 239.255.42.99
    data_port: 1511
    rigid_body_id: 1               # Motive's Streaming ID; 0 = by rigid_body_name
    rigid_body_name: ""
    version: auto                  # auto (Motive's SERVERINFO) | 3.0 .. 4.3

safety:                            # pre-arm checks and failsafes (flightstack/supervise/failsafe.py states the actions)
  prearm:
    max_tilt_deg: 10.0             # vehicle level before take-off
    max_gyro_rads: 0.1             # and still
    max_estimator_error_deg: 3.0   # estimate vs accelerometer tilt: estimator converged
    max_mocap_age_s: 0.05          # pose fresh
    min_mocap_rate_hz: 50.0
    max_mocap_tilt_error_deg: 5.0  # mocap tilt vs accelerometer tilt: catches a wrong axis mapping
    max_mocap_yaw_rate_error_rads: 0.2
    max_lateness_p99_us: 2000.0    # attitude-loop lateness over the last seconds
    max_mocap_latency_s: 0.05      # the pose delay measured against the gyro (once the vehicle has moved);
                                   # a hover holds at 60 ms and fails at 70 ms in SITL (schema.py says how)
  mocap_ride_through_s: 0.5        # pose gaps up to this are flown on the velocity observer; then blind descent
  blind_descent_mps: 0.5
  imu_max_consecutive_failures: 10 # 50 ms of failed reads -> IMU failed
  output_max_consecutive_failures: 10  # 50 ms of failed PWM writes -> outputs failed: disarm
  imu_stuck_samples: 40            # 200 ms of identical data -> IMU failed
  tipover_tilt_deg: 60.0           # crash / tip-over -> disarm
  tipover_time_s: 0.3
  # box in the local frame (x forward, y left, z up): |x|, |y| <= 100 m, z in [-5, 50] m, and it must contain the
  # take-off box [-0.5, 0.5] x [-0.5, 0.5] x [-0.1, 0.5] m around the origin
  geofence_min_m: [-4.0, -4.0, -1.0]
  geofence_max_m: [4.0, 4.0, 3.0]
  overrun_window_s: 1.0
  overrun_max_per_window: 20       # sustained overruns -> land
  estimator_divergence_deg: 8.0    # estimate vs mocap attitude for longer than the time below -> land
  estimator_divergence_time_s: 0.1
  sliding_trigger: 1.0             # |s| (rad/s) above this starts a reach-time check by (15) ...
  sliding_band: 0.2                # ... and |s| must be back below this by the bound plus the slack
  sliding_slack_s: 1.0
  link_hold_s: 2.0                 # GCS/offboard link lost: hold this long, then land
  mocap_innovation_m: 0.3          # mocap this far from the inertial prediction ...
  mocap_innovation_time_s: 0.3     # ... for this long: mocap not trusted
  mocap_max_rate_rads: 20.0        # mocap attitude turning faster than this between poses: not trusted
  mocap_heading_error_deg: 10.0    # mocap heading this far off the gyro's (10 s memory): not trusted
  mocap_latency_max_s: 0.05        # pose delay in flight above this -> MOCAP_LATENCY (README "Failsafes")
  degraded_max_tilt_deg: 15.0      # tilt limit of a failsafe landing on the mocap attitude or a weak motor
  authority:                       # loss of control authority (flightstack.supervise.failsafe.AuthorityMonitor) -> land
    residual_rads2: 9.0            # |commanded - measured| roll/pitch angular acceleration, while saturated
    time_s: 0.1                    # ... accumulated this long (50 % motor: caught 0.25 s after onset)
    filter_hz: 5.0                 # second-order low-pass on both sides
    motor_time_constant_s: 0.03    # the motors' lag applied to the command (as sim.plant.motor_time_constant_s)
    noise_factor: 3.0              # the threshold rises to 3 x the residual's RMS (a vibrating vehicle)
    noise_window_s: 2.0
    ground_band_m: 0.15            # not checked below this height (the ground pushes)
  descent:                         # the blind descent (flightstack.supervise.descent), at blind_descent_mps
    vz_gain_per_s: 2.0
    velocity_gain_per_s: 2.0       # damps the inertial horizontal velocity (sweep in the README)
    max_tilt_deg: 15.0
    u1_min_frac: 0.5               # U1 within [0.5, 1.3] g
    u1_max_frac: 1.3
    probe_frac: 0.85               # touchdown probe: thrust lowered to 0.85 g ...
    still_frac: 0.03               # ... the accelerometer at 1 g within 3 % for quiet_s: on the ground
    airborne_frac: 0.92            # ... below 0.92 g: still in the air, probe again after probe_retry_s
    quiet_s: 0.5
    probe_retry_s: 1.0
    eta_margin_s: 1.0              # the probe starts at height / rate + this

mavlink:                           # MAVLink 2 to ground stations and offboard clients (common dialect)
  system_id: 1
  component_id: 1                  # MAV_COMP_ID_AUTOPILOT1: clients expect the autopilot at component 1
  # pymavlink connection strings. SITL defaults: QGroundControl/MAVProxy listen on 14550, MAVSDK on 14540.
  links: ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540"]
  gcs_system_ids: [255, 245, 190]  # who may command the vehicle (QGC 255, MAVSDK 245, MAVProxy 255/190)
  heartbeat_timeout_s: 3.0         # GCS link lost after this long without a heartbeat
  offboard_timeout_s: 0.5          # offboard setpoint stream lost after this long
  params_overlay: params.yaml      # tuned parameters, written atomically; relative to the first --config file
  home_lat_deg: 47.397742          # fixed local origin for GLOBAL_POSITION_INT (a map needs one)
  home_lon_deg: 8.545594
  home_alt_m: 488.0
  max_messages_per_tick: 20        # bound on MAVLink messages handled per tick (a flooding client cannot stall)
  # MAVLink 2 signing: a key file from `flightstack keygen FILE` (64 hex chars, chmod 600; relative to the first
  # --config file). Set, every link signs and ignores unsigned/wrongly signed/replayed messages; "" = off.
  signing_key_file: ""
  # What the ground-station source flies (HOLD / TAKEOFF / LAND / RTL / missions / reposition):
  takeoff_altitude_m: 1.0          # take-off altitude above home when the command gives none
  takeoff_speed_mps: 0.5           # climb of the take-off ramp
  land_speed_mps: 0.4              # descent of LAND, RTL and a mission's land item
  cruise_speed_mps: 0.5            # mission legs, return and reposition (capped at the offboard approach speed 1 m/s)
  offboard_loss_land_s: 3.0        # offboard setpoints lost: hold this long, then land

sim:                               # the simulated world (flightstack sitl); ignored on the Pi
  seed: 1
  # The vehicle starts on the ground at the origin, yawed: nobody places it exactly on the mocap axes, and a
  # yawed vehicle lets the pre-arm check see a wrong mocap axis mapping.
  initial_yaw_deg: 15.0
  step_s: 0.002                    # RK4 step (<= 2 ms); events (loop deadlines, IMU samples, PWM latches) split it further
  plant:
    # Table 1 centre-of-mass offsets as mg·h/I (m·rad/s²): the paper's "high centre of mass".
    # Overlay config/nominal.yaml sets them to 0 for the nominal case.
    com_roll_z: 12.28
    com_roll_y: -0.35
    com_pitch_z: 12.56
    com_pitch_x: -0.16
    drag_per_s: [0.25, 0.25, 0.25, 0.0, 0.0, 0.0]   # the world's drag (the stack's model is vehicle.drag_per_s)
    motor_time_constant_s: 0.03    # ASSUMPTION (2212/920 kV with 10" props)
    rotor_inertia_kgm2: 3.0e-5     # ASSUMPTION
    thrust_coeff: 6.1e-6           # N/(rad/s)²: 5.4 N at ~940 rad/s, ASSUMPTION
    thrust_error: 0.0              # fractional error of the real thrust curve against the stack's (model error)
  imu:
    accel_noise_mps2: 0.05         # white noise (1 sigma) per sample ASSUMPTION (vibration included)
    gyro_noise_rads: 0.005         # ASSUMPTION
    gyro_bias_rads: [0.01, -0.008, 0.005]
    accel_bias_mps2: [0.0, 0.0, 0.0]
  pwm:
    oscillator_error: 0.0          # the real oscillator runs at oscillator_hz * (1 + error)
  mocap:
    rate_hz: 120.0
    latency_s: 0.004
    position_noise_m: 0.0005
    attitude_noise_rad: 0.002
    dropout_prob: 0.0
    axes: ned                      # the convention the emulated bridge sends
    protocol: mavlink              # mavlink (a bridge) | natnet (an emulated Motive; needs mocap.source: natnet)
    natnet_version: "4.1"
  disturbance:
    wind_mps: [0.0, 0.0, 0.0]
    gusts: []                      # e.g. [{start_s: 10, duration_s: 3, wind_mps: [5, 0, 0]}]
    random_force_max_n: 0.0        # Fig. 6c: up to 12 N (the experiment's wind sets 12)
    # The random force's spectrum (sim/world/disturbances.py): a new draw every period (white through a
    # zero-order hold, flat to 0.443 / period Hz), uniform in the ball |F| <= max ("ball") or per axis ("box").
    # Fig. 6c gives only the bound; 1/120 s is the one sample period the paper gives for the position
    # dynamics (its position loop), and the ball keeps |F| within the stated bound. The sweep of the PID /
    # finite-time ratio over both: sim/experiments/__init__.py.
    random_force_period_s: 0.0083333333
    random_force_shape: ball
    random_force_axes: [true, true, false]   # world axes that get it (horizontal: "windy weather")
    torque_nm: [0.0, 0.0, 0.0]
  ground:
    crash_speed_mps: 2.0
    crash_tilt_deg: 60.0
