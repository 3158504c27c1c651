# imu-gateway's default configuration. Every key can also be given as a flag
# (`imu-gateway run --help`); flags override this file.

# Byte source. Leave unset to run on the built-in simulated IMU ("sim").
# Examples: /dev/rfcomm0,115200   tcp:192.168.4.1:2000   udpin:0.0.0.0:5760   file:flight.bin
# source: sim

# Wire protocol: 1 = raw 12-bit ADC counts (the device's default), 2 = ASCII floats.
protocol: 1
# Protocol-1 field variant: auto (detect from the stream), 9 (no frame counter) or 10 (with counter).
frame_variant: auto

# Sensor board: ts1, ts2 (shipped) or a path to a board YAML file.
board: ts2
# Accelerometer g-select range set on the board: 1.5g, 2g, 4g or 6g.
accel_range: 4g
# Nominal sample rate of the IMU, Hz per channel.
rate_hz: 510

# Attitude estimator.
estimator: helicopter

# MAVLink identity. component: vehicle (component 1, a helicopter QGroundControl
# shows) or imu (component 200, MAV_TYPE_IMU, to sit beside a real autopilot).
sysid: 1
component: vehicle

# Where MAVLink goes, mavutil syntax: udpout:HOST:PORT, udpin:HOST:PORT, tlog:PATH.
outputs:
  - udpout:127.0.0.1:14550

# Messages per second. They are sent on the sample clock (every N-th sample).
# 0 turns a message off.
message_rates_hz:
  HEARTBEAT: 1
  SYS_STATUS: 1
  SYSTEM_TIME: 1
  ATTITUDE: 50
  # QGroundControl stops reading ATTITUDE once a quaternion arrives: send one
  # attitude form unless a tool of yours needs both.
  ATTITUDE_QUATERNION: 0
  RAW_IMU: 10
  SCALED_IMU: 10
  HIGHRES_IMU: 10
  # Vibration per axis (m/s², QGroundControl's vibration widget) and accelerometer clipping counts.
  VIBRATION: 2

# Where PARAM_SET from a ground station persists (an overrides file, applied
# at every start). Unset: next to --config FILE as FILE.params.yaml, or
# ~/.config/imu-gateway/params.yaml without one.
# params_file: imu-gateway.params.yaml

# MAVLink 2 signing: a file holding a 32-byte secret (raw, or 64 hex digits).
# Outgoing packets are signed; incoming writes (PARAM_SET, commands) must be
# signed with the same key. Signing authenticates and stops replays; it does
# not encrypt: anyone on the link can still read the telemetry.
# signing_key: mavlink.key
# With signing on, udpin/tcpin clients get telemetry only once they have sent
# a correctly signed message, unless this is true.
signing_unsigned_listeners: false
