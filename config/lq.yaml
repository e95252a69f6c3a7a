# LQ with integral action (paper eq. 26-30), LQSettings.from_yaml. Weights on y = [u_mid, q] (rad).
# Eq. 29's first term weights the tracking error and the elastic displacement: u_mid gets ten
# times the angle's weight, the ratio of the MPC's Table II Test 1 (3000 : 300).
# Tuned to the MPC's rise time on lq-vs-mpc (0.253 s) by `flexlink-experiment --scenario
# lq-vs-mpc --tune-lq`, which scales Q_y and Q_w by one common factor (ratios and R fixed).
# The angle-only variant (no weight on u_mid) is config/lq_angle_only.yaml.
q_weights: [16946.0, 1694.6]
integral_weight: 5648.7
r_weight: 1.0
torque_min: -10.0
torque_max: 10.0
torque_rate_max: 0.5
feedforward: true
