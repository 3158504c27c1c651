# Sensor board TS2: MMA7260Q accelerometer + InvenSense IDG-500 / IXZ-500
# gyros (±500 °/s, 2 mV/(°/s)): coarse resolution, large range (helicopter flight).
name: TS2
source: >-
  Table 6.6 of "Implementación de Unidad de Mediciones Inerciales (IMU) para
  Robótica Utilizando Filtro de Kalman" (Universidad Simón Bolívar, 2010),
  cost-function calibration on the 1-DOF rig.
vref_v: 3.3
adc_bits: 12
gyro_range_dps: 500
# Body axis (FRD) <- board channel, with sign. The board's channels already
# are body axes in this project's convention.
mounting: {x: +x, y: +y, z: +z}
# acceleration_g = k_g_per_v * (volts - bias_v), per g-select range
accel:
  1.5g: {x: {bias_v: 1.86, k_g_per_v: 1.21}, y: {bias_v: 1.84, k_g_per_v: 1.22}, z: {bias_v: 1.95, k_g_per_v: 1.19}}
  2g:   {x: {bias_v: 1.85, k_g_per_v: 1.62}, y: {bias_v: 1.85, k_g_per_v: 1.62}, z: {bias_v: 1.93, k_g_per_v: 1.61}}
  4g:   {x: {bias_v: 1.83, k_g_per_v: 3.28}, y: {bias_v: 1.86, k_g_per_v: 3.28}, z: {bias_v: 1.88, k_g_per_v: 3.24}}
  6g:   {x: {bias_v: 1.82, k_g_per_v: 4.88}, y: {bias_v: 1.87, k_g_per_v: 4.91}, z: {bias_v: 1.86, k_g_per_v: 4.55}}
# rate_dps = k_dps_per_v * (volts - bias_v)
gyro:
  x: {bias_v: 1.56,  k_dps_per_v: 1284.0}
  y: {bias_v: 1.547, k_dps_per_v: 1304.4}
  z: {bias_v: 1.575, k_dps_per_v: 1231.0}
