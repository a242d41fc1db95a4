# Inertial parameters of the payload and their uncertainty box.
# Layout of values and delta (10 entries):
#   [m, rcx, rcy, rcz, Ixx, Ixy, Ixz, Iyy, Iyz, Izz]
#   m in kg; rc = payload centre of mass in the payload frame, m;
#   I = inertia about the payload CoM in the payload frame axes, kg*m^2.

# Frame the parameters are expressed in (payload / flange frame).
string frame_id
# Nominal parameter values, layout above (kg, m, kg*m^2).
float64[10] values
# Half-widths of the uncertainty box around values, same layout and units.
float64[10] delta
