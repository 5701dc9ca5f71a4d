# The device-side local force model (topic tissue/local_force_model, about 1 kHz): the
# simulation's answer to one stylus pose, which the device's force loop evaluates at the
# device's own position every tick. With d(x) = normal . (anchor - x), the depth of x below
# the surface plane at `anchor`, and d0 = max(d(position), 0):
#
#   F(x) = force + stiffness * (d(x) - d0) * normal   where d(x) > 0,
#   F(x) = 0                                          where d(x) <= 0,
#
# and the part of F along -normal removed (the tissue pushes the hand out, never pulls it
# in). Frame: header.frame_id (the stylus base frame of the simulation's namespace).

uint8 KIND_NONE = 0    # render no force (out of contact, or the simulation ended it)
uint8 KIND_PLANE = 1   # the formula above
uint8 KIND_GRASP = 2   # the instrument grasps the tissue: a spring to the grasped point,
                       # F(x) = force + stiffness * (position - x), pulling too; when the
                       # next model is of another kind (opened, slipped) the driver ramps
                       # from the grasp's force to it over its ramp time
# A receiver drops a model of any other kind and counts it (the force then ramps out as
# when models stop coming).

std_msgs/Header header               # stamp: that of the stylus/pose this model answers
uint8 kind                           # KIND_*
builtin_interfaces/Duration valid_for  # render it at most this long after it arrived;
                                       # 0: the driver's own wrench_timeout_s. The driver
                                       # keeps the shorter of the two, then ramps to zero.
geometry_msgs/Point position         # the answered pose's tip position p0 [m]
geometry_msgs/Vector3 force          # the simulation's force on the hand at p0, F0 [N]
geometry_msgs/Point anchor           # surface point s: the contact node at rest [m]
geometry_msgs/Vector3 normal         # outward unit normal n of the surface at s
float64 stiffness                    # k = dFc/dd, the tissue's normal stiffness at d0 [N/m]
