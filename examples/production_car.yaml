# roadfriction on a production car with no independent ground-speed sensor (the simulator's
# "production" scenario): every wheel brakes and the speed the ABS unit sends is the mean of
# those braked wheels, so the ground speed comes from the ground-speed observer instead: the
# ESC's longitudinal accelerometer integrated through each brake, its offset (and the road's
# grade) learned between brakes from the undriven rear wheels. Accelerations give verdicts too
# (the driven front wheels' slip slope against the free rear axle: the "traction" scenario).
#   roadfriction simulate --scenario production --out production.log --truth production.json
#   roadfriction replay production.log --config examples/production_car.yaml --truth production.json
schema_version: 1

estimator:
  vehicle:
    drive: front                 # the rear axle rolls freely between brakes
    pitch_gradient_deg_per_g: 1.0
  velocity:
    reference_wheels: []         # no wheel rolls freely while braking
  traction:
    enabled: true                # verdicts while accelerating, from the driven front wheels
  braking:
    braked_wheels: [fl, fr, rl, rr]
    brake_share: {fl: 0.35, fr: 0.35, rl: 0.15, rr: 0.15}

can:
  acceleration: {message: VehicleAccel, signal: LongAccel}
  brake: {message: BrakeStatus, switch: BrakeSwitch, pressure: BrakePressure, abs_active: AbsActive}
  drive: {message: Powertrain, accel_pedal: AccelPedal, drive_torque: DriveTorque}
  messages:
    BrakeStatus:
      counter: {signal: BrakeStatusCounter}
      checksum: {signal: BrakeStatusCrc, algorithm: e2e_crc8_j1850}
