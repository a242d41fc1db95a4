# Piecewise Bezier trajectory of the end effector pose.

# Stamp and frame_id = base frame the trajectory is expressed in.
std_msgs/Header header
# The arm the trajectory was planned for ("panda", "fr3", ...); empty means "panda".
string robot
# End-effector frame whose pose the trajectory describes.
string ee_frame
# Names of the robot joints, in the order of start_positions.
string[] joint_names
# Joint configuration the trajectory starts from, rad.
float64[] start_positions
# Orientation the rotation vector phi is measured from, base frame.
geometry_msgs/Quaternion reference_orientation
# Dimension of a control point: 6 = x y z position (m), then 3 rotation-vector components (rad).
uint32 dimension
# Bezier degree of every segment (degree + 1 control points per segment).
uint32 degree
# Duration of each segment, s.
float64[] segment_durations
# Control points, row-major: segment, control point, dimension (m and rad).
float64[] control_points

# tbar_kind values: tbar is the final time, or the time of a waypoint.
uint8 TBAR_FINAL=0
uint8 TBAR_WAYPOINT=1
# Which time tbar refers to (TBAR_FINAL or TBAR_WAYPOINT).
uint8 tbar_kind
# Time at which the task (position, velocity) is evaluated, s from start.
float64 tbar
# True if the tracking controller uses integral action.
bool integral_action
# Nominal payload p_c the trajectory was planned for (PayloadParameters' layout, 10 values);
# empty: not stated. A controller whose own p_c differs refuses the trajectory.
float64[] payload_nominal
# Joint friction the tracking law compensates, [F_c (one per joint, N*m), F_v (N*m*s/rad)];
# zeros or empty: none (the paper's law). A controller compensating other values refuses the
# trajectory. (Senders fill it: an empty float64[] can end the message where rmw_fastrtps's
# rmw_serialize counts 4 bytes of alignment it never writes, which rosbags then refuses.)
float64[] friction_compensation
