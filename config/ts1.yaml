# Sensor board TS1: MMA7260Q accelerometer + two STMicro LPR503AL gyros
# (±120 °/s, 8.3 mV/(°/s)): fine resolution, small range.
name: TS1
source: >-
  Table 6.6 of "Implementación de Unidad de Mediciones Inerciales (IMU) para
  Robótica Utilizando Filtro de Kalman" (Universidad Simón Bolívar, 2010),
  cost-function calibration on the 1-DOF rig.
vref_v: 3.3
adc_bits: 12
gyro_range_dps: 120
# Body axis (FRD) <- board channel, with sign. The board's channels already
# are body axes in this project's convention.
mounting: {x: +x, y: +y, z: +z}
# acceleration_g = k_g_per_v * (volts - bias_v), per g-select range
accel:
  1.5g: {x: {bias_v: 1.82, k_g_per_v: 1.21}, y: {bias_v: 1.92, k_g_per_v: 1.36}, z: {bias_v: 1.86, k_g_per_v: 1.27}}
  2g:   {x: {bias_v: 1.81, k_g_per_v: 1.59}, y: {bias_v: 1.90, k_g_per_v: 1.79}, z: {bias_v: 1.85, k_g_per_v: 1.85}}
  4g:   {x: {bias_v: 1.82, k_g_per_v: 3.22}, y: {bias_v: 1.87, k_g_per_v: 3.58}, z: {bias_v: 1.82, k_g_per_v: 3.34}}
  6g:   {x: {bias_v: 1.83, k_g_per_v: 5.19}, y: {bias_v: 1.86, k_g_per_v: 5.31}, z: {bias_v: 1.81, k_g_per_v: 4.88}}
# rate_dps = k_dps_per_v * (volts - bias_v)
gyro:
  x: {bias_v: 1.42, k_dps_per_v: 133.30}
  y: {bias_v: 1.51, k_dps_per_v: 130.00}
  z: {bias_v: 1.53, k_dps_per_v: 130.80}
