# LQ with integral action, angle-only variant: no weight on the elastic displacement (Q_y(u_mid) = 0).
# Not the paper's eq. 29 (whose first term weights the tracking error *and* the elastic
# displacement; that is config/lq.yaml): kept to show what the weight on u_mid buys.
# Tuned to the MPC's rise time on lq-vs-mpc by `flexlink-experiment --scenario lq-vs-mpc
# --lq-settings lq_angle_only --tune-lq`, which scales Q_y and Q_w by one common factor (a zero
# stays zero). Weights on y = [u_mid (rad), q (rad)].
q_weights: [0.0, 1365.6]
integral_weight: 4552.0
r_weight: 1.0
torque_min: -10.0
torque_max: 10.0
torque_rate_max: 0.5
feedforward: true
