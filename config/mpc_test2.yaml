# Incremental MPC, paper Table II "Test 2" (-15 -> +10 deg). Read by MPCSettings.from_yaml.
# Outputs are y = [u_mid (rad), q (rad)]: the paper's Q(1,1) = 200 is on q and Q(2,2) = 4000 on
# the mid-span rotation u6, so q_weights = [4000, 200] here.
prediction_horizon: 500
control_horizon: 10
q_weights: [4000.0, 200.0]
r_weight: 1.0
# Actuator: LinkParameters.torque_limit = 10 N m; rate 0.5 N m per 1 ms sample (500 N m/s),
# chosen so the drive never sees a torque step larger than 5 % of its range in one period.
torque_min: -10.0
torque_max: 10.0
torque_rate_min: -0.5
torque_rate_max: 0.5
# Soft output bounds: mid-span rotation +-0.03 rad (about 1.5x the static bending of the link held
# horizontal), hub +-25 deg from vertical (the rig's range, paper section III).
output_min: [-0.03, -0.436332]
output_max: [0.03, 0.436332]
output_constraint_stride: 20
slack_weight_linear: 1000.0
slack_weight_quadratic: 100000.0
# QP solver: daqp (dual active set, the default: fastest at the p99, exact) or osqp;
# docs/control.md, "QP back-ends". Every solution is checked against the KKT conditions to
# qp_certificate_tol (scaled residuals) and counted on diagnostics when it fails.
qp_backend: daqp
qp_certificate_tol: 1.0e-6
solver_max_iter: 1000
solver_time_limit_s: 0.0
solver_eps_abs: 1.0e-5
solver_eps_rel: 1.0e-5
fallback_after_failures: 5
