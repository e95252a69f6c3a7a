"""Topic names of one rig (the contract in docs/design.md).

All names are relative, so ``--ros-args -r __ns:=/rig1`` puts a whole rig in a namespace and two
rigs never see each other's data. Some names are absolute, because they belong to ROS, not to the
rig: ``/tf`` and ``/tf_static`` (where every tf2 listener looks, as robot_state_publisher
publishes them; a namespaced rig prefixes its frames, :func:`frame_prefix_of`), ``/clock`` and
``/diagnostics`` (where aggregators and ``rqt_robot_monitor`` look; each status name carries the
node's fully qualified name). A node of ours started in a namespace moves ``/clock`` and
``/diagnostics`` into it (``/rig1/clock``, ``/rig1/diagnostics``: flexlink_ros.node_main), so two
lock-step rigs keep their own sim time and each rig's statuses stay its own.
"""

__all__ = [
    "JOINT_STATES", "STRAIN", "TORQUE_COMMAND", "REFERENCE", "REFERENCE_TRAJECTORY", "ESTIMATED_STATE",
    "ESTIMATED_STRAIN", "DIAGNOSTICS", "CLOCK", "JOINT_NAME", "RIG_TOPICS",
    "ROBOT_DESCRIPTION", "LINK_MARKERS", "TF", "TF_STATIC", "TRUE_STATE", "DISPLAY_TOPICS",
    "frame_prefix_of",
]

JOINT_STATES = "joint_states"        # sensor_msgs/JointState: joint 'hub' position [rad], velocity [rad/s], effort [N m] applied
STRAIN = "strain"                    # std_msgs/Float64: measured strain at the gauge (dimensionless, bias removed)
TORQUE_COMMAND = "torque_command"    # std_msgs/Float64: requested hub torque [N m]
REFERENCE = "reference"              # std_msgs/Float64: hub angle set-point [rad]
REFERENCE_TRAJECTORY = "reference_trajectory"  # trajectory_msgs/JointTrajectory: scheduled set-points of joint 'hub'
ESTIMATED_STATE = "estimated_state"  # flexlink_msgs/LinkState: see flexlink_ros.state_msg
ESTIMATED_STRAIN = "estimated_strain"  # std_msgs/Float64: strain at the gauge from the estimate
DIAGNOSTICS = "/diagnostics"         # diagnostic_msgs/DiagnosticArray, absolute as ROS tools expect
CLOCK = "/clock"                     # rosgraph_msgs/Clock, published by the simulator in lock-step mode

JOINT_NAME = "hub"

# topic -> ROS message type, for the recorder and the report (type names as rosbags spells them).
RIG_TOPICS = {
    JOINT_STATES: "sensor_msgs/msg/JointState",
    STRAIN: "std_msgs/msg/Float64",
    TORQUE_COMMAND: "std_msgs/msg/Float64",
    REFERENCE: "std_msgs/msg/Float64",
    REFERENCE_TRAJECTORY: "trajectory_msgs/msg/JointTrajectory",
    ESTIMATED_STATE: "flexlink_msgs/msg/LinkState",
    ESTIMATED_STRAIN: "std_msgs/msg/Float64",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
}

# Display topics (docs/visualization.md): not part of the loop; the recorder records them too.
ROBOT_DESCRIPTION = "robot_description"  # std_msgs/String: the URDF, transient-local, depth 1
LINK_MARKERS = "link_markers"        # visualization_msgs/MarkerArray: the deflected link (frame "base")
TF = "/tf"                           # tf2_msgs/TFMessage: base -> link at the hub angle (absolute: tf2's)
TF_STATIC = "/tf_static"             # tf2_msgs/TFMessage: the URDF's fixed joints, transient-local
TRUE_STATE = "true_state"            # flexlink_msgs/LinkState: the simulator's true state (optional)
DISPLAY_TOPICS = {
    ROBOT_DESCRIPTION: "std_msgs/msg/String",
    LINK_MARKERS: "visualization_msgs/msg/MarkerArray",
    TF: "tf2_msgs/msg/TFMessage",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    TRUE_STATE: "flexlink_msgs/msg/LinkState",
}


def frame_prefix_of(namespace: str | None) -> str:
    """The frame prefix of a rig in ``namespace`` (robot_state_publisher's ``frame_prefix``
    convention): ``"rig1/"`` for ``/rig1``, ``"lab/rig_1/"`` for ``/lab/rig_1``, ``""`` at the
    root (the frames keep their plain names)."""
    ns = (namespace or "").strip("/")
    return f"{ns}/" if ns else ""
