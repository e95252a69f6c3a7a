# The state of the flexible link at one sample: the observer's estimate (estimated_state,
# estimator_node) or the simulator's true state (true_state, sim_node).

# stamp: the sample time of the joint_states measurement this state belongs to (the plant's
# stamp, not the time of publication), so each estimate pairs with its sample and the latency
# through the loop can be read from a bag. frame_id: empty (joint and modal coordinates).
std_msgs/Header header

# The hub joint "hub" (also the entries "q" and "dq" of state).
float64 hub_angle        # [rad], counter-clockwise from the rest direction
float64 hub_velocity     # [rad/s]

# The torque the plant applied at this sample [N m] (its joint_states effort).
float64 applied_torque

# Surface bending strain at the strain gauge (dimensionless; 1e-6 = 1 microstrain), from the
# state; the same value estimator_node publishes on estimated_strain.
float64 strain

# The full state, one entry per name: x = [u1..un, q, du1..dun, dq], n = 3 x the number of
# finite elements (per node: axial displacement [m], transverse displacement [m], rotation
# [rad], in the co-rotating frame of the hub; du = their rates), followed by any extra
# observer states (e.g. "torque_offset" [N m], a disturbance estimate).
string[] state_names
float64[] state
