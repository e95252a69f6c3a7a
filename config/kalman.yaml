# Steady-state Kalman observer / EKF noise model (KalmanSettings.from_yaml).
# Encoder quantisation: 4000 cpr x4 -> 2 pi / 16000 rad per count, std = count / sqrt(12).
position_noise_std: 1.1336e-4
torque_noise_std: 0.05
state_noise_std: 1.0e-7
# Offset-free estimation: a torque-offset state absorbs gravity-model and friction errors.
disturbance: true
disturbance_noise_std: 2.0e-3
# White measurement noise (no x_m state); set a pole in (0, 1) for coloured noise.
measurement_noise_pole: 0.0
measurement_noise_colour_std: 0.0
