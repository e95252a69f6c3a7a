# LQ with integral action (paper eq. 26-30), LQSettings.from_yaml. Weights on y = [u_mid, q].
# Tuned to the MPC's rise time on lq-vs-mpc (0.254 s) by `flexlink-experiment --scenario lq-vs-mpc
# --tune-lq` (bisection on a common scale of the angle and integral weights).
q_weights: [0.0, 1365.6]
integral_weight: 4552.0
r_weight: 1.0
torque_min: -10.0
torque_max: 10.0
torque_rate_max: 0.5
feedforward: true
