# One haptic step of the simulation, as recorded into bags (not a live topic).
builtin_interfaces/Time stamp   # stamp of the stylus pose this step answered
geometry_msgs/Point stylus      # stylus tip [m], stylus_base
geometry_msgs/Vector3 force     # reaction force on the stylus [N], stylus_base
int32 contact_node              # contacted coarse node, -1 when there is no contact
float64 depth                   # penetration below the rest surface [m]
int32 rings                     # rings subdivided around the contact (0: none)
float64 kh_area                 # K'h of the subdivided area [N/m]
float64 km_area                 # K'm of the subdivided area [N/m]
float64 step_time_us            # wall time of the step [us]
float64 energy                  # potential + kinetic energy of the mesh [J]
