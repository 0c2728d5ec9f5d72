# Ackermann-style drive command of a car-like (bicycle) follower, seed 000 §5.3.
#
# No ackermann_msgs wheel exists on this stack, so this message follows the conventions of
# ackermann_msgs/AckermannDrive with a header. The world applies `acceleration` (longitudinal
# drive acceleration F_x/m, drag and rolling resistance already compensated) and `steering_angle`
# (road-wheel angle) held over one step; `speed` is the speed the follower expects at the end of
# the step (informational).
std_msgs/Header header            # stamp = the pose stamp the command answers; frame <vehicle>/base_link
float64 steering_angle            # rad, road-wheel angle, positive = left
float64 steering_angle_velocity   # rad/s, rate the steering moves at (informational)
float64 speed                     # m/s, expected surge speed at the end of the step
float64 acceleration              # m/s^2, longitudinal drive acceleration (applied)
float64 jerk                      # m/s^3 (unused, 0)
