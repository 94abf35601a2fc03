# roadfriction configuration. Every value below is the default (the thesis's test car and
# estimator, Uchanski 2001) except can.brake and can.messages, which map the optional
# BrakeStatus frame of the project DBC; delete a line to keep its default. Units are in the key names.
# Check a file with:  roadfriction check-config config.yaml
schema_version: 1

estimator:
  vehicle:                       # appendix A, tables A.1-A.2
    mass_kg: 2000.0
    cg_to_front_axle_m: 1.36
    cg_to_rear_axle_m: 1.62
    cg_height_m: 0.49
    pitch_inertia_kgm2: 2549.0
    rolling_resistance_n: 172.0
    drag_coefficient_kg_per_m: 0.53
    static_load_n: {fl: 5297.0, fr: 5396.0, rl: 4416.0, rr: 4513.0}
    effective_radius_m: {fl: 0.321, fr: 0.321, rl: 0.321, rr: 0.321}

  sampling:
    period_s: 0.01               # nominal wheel-speed sample period
    max_gap_s: 0.05              # a longer step (or a timestamp going back) restarts the filters

  differentiator:                # Optimal FIR Derivative of velocity, section 4.5 / 4.7
    length: 40                   # taps
    second_difference_bound_mps: 0.0002   # Δ2 on |v[n+1] - 2 v[n] + v[n-1]|, m/s
    noise_variance_m2ps2: 0.04   # σ² of the velocity samples, (m/s)²
    delay_samples: 1             # d: the estimate refers to n - d + 1/2

  velocity:
    reference_wheels: [rl, rr]   # free-rolling wheels giving ground speed; [] = separate input
    wheel_speed_lag_s: 0.005     # a wheel speed refers to this long before its frame (a separate
                                 # ground speed is advanced to that instant)
    smoothing: false             # true: ground speed at the points' instant by a local quadratic fit

  braking:
    braked_wheels: [fl]          # the thesis brakes the front-left wheel only
    brake_share: {fl: 1.0}       # share of the total braking force per braked wheel

  normal_force:
    model: quasi_static          # or: pitch (spring-damper model of appendix B)
    suspension_stiffness_n_per_m: 30000.0
    suspension_damping_ns_per_m: 3000.0

  slip:
    min_speed_mps: 3.0           # below this slip is not computed

  rls:                           # s = µ/k + δ, section 2.2.3
    forgetting_factor: 1.0
    initial_covariance: 10000.0
    min_points: 10
    min_mu_span: 0.1

  maneuver:
    start_mu: 0.05
    end_mu: 0.03
    end_hold_s: 0.2
    max_duration_s: 20.0
    mu_cut: 0.4                  # k is read at this friction demand (k_0.4)
    light_mu_cut: 0.25           # and at this one for light brakes (null: no light tier)
    max_slip: 0.15               # beyond: wheel unstable, not fitted
    max_slip_rate_per_s: 2.0

  classifier:                    # sections 5.5.2-5.5.3
    k_star_factory: 30.0         # dry-road reference slope before self-calibration
    high_ratio: 0.94             # k_µcut / k* above this: HIGH
    low_ratio: null              # optional LOW level, e.g. 0.75
    high_bound_mu: 0.71          # µmax a HIGH verdict promises
    max_age_s: 600.0             # an estimate older than this is NOT_AVAILABLE
    light_high_ratio: null       # the light tier's HIGH line (null: a light brake never says HIGH)
    light_reduced_ratio: 0.85    # a light brake at or below this ratio is REDUCED
    outlier_tolerance: 0.12      # a wheel this far (log k ratio) from the median is left out
    max_plausible_mu: 1.3        # a held demand beyond this: implausible inputs, no verdict
    plausible_k: [5.0, 100.0]    # slip slopes a tyre can have
    max_wheel_spread: 0.35       # wheels spreading more (log): implausible, no verdict

  calibration:
    mu_cal: 0.6                  # vehicle demand that proves a high-friction road
    buffer_maneuvers: 20         # proven brakes k* is formed from (winsorised mean, drift line)
    memory_maneuvers: 20.0       # a proven brake's weight falls to 1/e after this many brakes
    scatter_floor: 0.03          # smallest brake-to-brake scatter of log k assumed
    change_threshold: 6.0        # CUSUM alarm (scatters): a change of tyre restarts k*
    change_drift: 0.5
    offset_maneuvers: 20         # maneuvers each wheel's factor against the front axle averages

can:                             # role mapping: which frames feed the estimator
  # dbc: /etc/roadfriction/vehicle.dbc   # the vehicle's DBC (relative: to this file); unset:
  #                              # the project DBC dbc/roadfriction.dbc, shipped in the package
  bus: {interface: socketcan, channel: can0}
  wheels:                        # circumferential wheel speeds r*omega; unit default: the DBC's
    fl: {message: WheelSpeeds, signal: WheelSpeedFL}
    fr: {message: WheelSpeeds, signal: WheelSpeedFR}
    rl: {message: WheelSpeeds, signal: WheelSpeedRL}
    rr: {message: WheelSpeeds, signal: WheelSpeedRR}
  # velocity: a ground-speed signal, needed when estimator.velocity.reference_wheels is []:
  #   {message: VehicleSpeed, signal: VehicleSpeed, qualifier: {signal: VehicleSpeedQualifier}}
  brake: {message: BrakeStatus, switch: BrakeSwitch, pressure: BrakePressure, abs_active: AbsActive}
  messages:                      # per-message timing (default: GenMsgCycleTime) and integrity
    WheelSpeeds: {timeout_cycles: 10}
    BrakeStatus:
      counter: {signal: BrakeStatusCounter, modulus: 15}
      checksum: {signal: BrakeStatusCrc, algorithm: e2e_crc8_j1850}   # data ID: E2EDataID
  output: {message: RoadFriction}  # from the project DBC shipped with the package
  fault_hold_s: 1.0              # an error-passive / bus-off error frame keeps FAULTY this long

files:
  state_file: /var/lib/roadfriction/calibration.json
  tap_cache_dir: /var/cache/roadfriction
