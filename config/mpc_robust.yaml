# Incremental MPC for a rig that is not exactly its model: the default preset of mpc_node and
# flexlink-bringup (the paper's Table II presets mpc_test1/mpc_test2 stay for the fidelity table).
# Robust by the linear check (flexlink-robustness) and by Monte Carlo with the plant drawn from
# config/uncertainty_default.yaml and the model held at Table I: stable with a disk margin of at
# least 0.5 on every corner and every draw, where mpc_test1 is unstable on some (a limit cycle
# at the second or third free-hub mode). How it was chosen and what it costs: docs/control.md,
# "A robust default preset".
# What changed from mpc_test1, and why: the torque-increment weight R 1 -> 50 and the control
# horizon Hc 10 -> 60. With Hc = 10 the optimiser must make the whole torque change in the first
# 10 ms, which makes the controller's gain from the measured angle to the torque large at every
# frequency (~200-400 N m/rad from 50 to 450 Hz): a loop gain of 0.6-0.7 at the flexible modes,
# which a few per cent of stiffness or hub-inertia error turns into an instability. A longer
# control horizon and a heavier increment weight cut that high-frequency gain by ~3x; the angle
# weight doubled (300 -> 600) keeps the rise time of Test 1 (0.24 s, overshoot 3.7 %).
prediction_horizon: 400
control_horizon: 60
prediction_max_frequency_hz: 0.0
q_weights: [3000.0, 600.0]
r_weight: 50.0
torque_min: -10.0
torque_max: 10.0
torque_rate_min: -0.5
torque_rate_max: 0.5
output_min: [-0.03, -0.436332]
output_max: [0.03, 0.436332]
output_constraint_stride: 20
slack_weight_linear: 1000.0
slack_weight_quadratic: 100000.0
qp_backend: daqp
qp_certificate_tol: 1.0e-6
solver_max_iter: 1000
solver_time_limit_s: 0.0
solver_eps_abs: 1.0e-5
solver_eps_rel: 1.0e-5
fallback_after_failures: 5
