# roadfriction on a Toyota RAV4 (2018), reading the car's own DBC (opendbc's
# toyota_nodsu_pt_generated.dbc). This is the acceptance case of the comma2k19 minute in
# ../shared/data/comma2k19-rav4/ (relative to the repository):
#   roadfriction replay ../shared/data/comma2k19-rav4/bus0.log.gz --config examples/toyota_rav4.yaml
# On a car, point can.dbc at your copy of the DBC. Vehicle values are typical published figures
# for the model, not measured: refine them (mass with driver, axle loads) before trusting k.
schema_version: 1

estimator:
  vehicle:
    mass_kg: 1700.0
    cg_to_front_axle_m: 1.12
    cg_to_rear_axle_m: 1.54
    cg_height_m: 0.63
    pitch_inertia_kgm2: 2700.0
    rolling_resistance_n: 160.0
    drag_coefficient_kg_per_m: 0.55
    static_load_n: {fl: 4836.0, fr: 4836.0, rl: 3502.0, rr: 3502.0}
    effective_radius_m: {fl: 0.35, fr: 0.35, rl: 0.35, rr: 0.35}
    drive: front                 # front-wheel drive (the AWD variant drives the rear on demand)
  sampling:
    period_s: 0.012              # WHEEL_SPEEDS arrives at about 83 Hz
    max_gap_s: 0.06
  velocity:
    reference_wheels: []         # every wheel brakes: no wheel rolls freely
  ground_speed:
    accel_period_s: 0.012        # KINEMATICS arrives at about 83 Hz
    bias_walk_mps2_per_sqrt_s: 0.02   # the minute is on San Francisco's hills
  braking:
    braked_wheels: [fl, fr, rl, rr]
    brake_share: {fl: 0.35, fr: 0.35, rl: 0.15, rr: 0.15}

can:
  dbc: ../../shared/data/comma2k19-rav4/toyota_nodsu_pt_generated.dbc   # loads with strict=False
  wheels:                        # big-endian, factor 0.01, offset -67.67 km/h
    fl: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_FL}
    fr: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_FR}
    rl: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_RL}
    rr: {message: WHEEL_SPEEDS, signal: WHEEL_SPEED_RR}
  # SPEED is the mean of the four wheel speeds (it slips with them): no ground speed while
  # braking. The ground speed comes from the observer on the ESC's accelerometer, KINEMATICS
  # ACCEL_X, which reads deceleration positive (sign -1): over the minute its integral
  # against the wheel speeds' change fits dv = -0.95 * integral(ACCEL_X dt) in 2 s windows
  # (correlation 0.85, the rest is grade), offset within 0.02 m/s^2 of zero (the observer
  # learns the rest). The minute has no usable brake switch (PCM_CRUISE_2.BRAKE_PRESSED stays
  # 0), so braking is inferred from the deceleration.
  # Its DBC range [0, 65535] would drop every negative value: valid_range replaces it.
  acceleration: {message: KINEMATICS, signal: ACCEL_X, sign: -1, valid_range: [-20, 20]}
  drive: {message: GAS_PEDAL, accel_pedal: GAS_PEDAL}
  velocity: {message: SPEED, signal: SPEED, kind: wheel_based}
  messages:
    WHEEL_SPEEDS: {cycle_time_s: 0.012}
    KINEMATICS: {cycle_time_s: 0.012}
    GAS_PEDAL: {cycle_time_s: 0.032}
    SPEED:
      cycle_time_s: 0.024
      checksum: {signal: CHECKSUM, algorithm: toyota}

