# Status of one follower's formation controller, published once per control step.
#
# header.stamp is the stamp of the own pose the command of this step answers; header.frame_id = "map".
std_msgs/Header header
string vehicle                      # e.g. "f1"
string controller                   # e.g. "nn_adaptive/engineered"

FormationSpec commanded             # f_c: the specification the follower was told
FormationSpec desired               # f_d: the command-filtered specification the law tracks
FormationSpec measured              # f: the specification realised now
float64[] formation_error           # e = f_d - f (m, rad, ...) in the scheme's own coordinates
float64 position_error              # m: distance between the desired slot (of f_c) and the vehicle

float64[] leader_term_estimate      # controller's estimate of the unknown leader term (NN: Delta_hat, m/s and rad/s)
float64[] leader_term_true          # the true value where known to the simulation (empty otherwise)
float64 adaptive_gain               # k_N (NN) or 0
float64[] reference_motion_estimate # the reference's (leader's) motion estimated from its poses: [vx, vy, r, ax, ay, r_dot] (map frame; m/s, rad/s, m/s^2, rad/s^2), empty if none

float64 commanded_speed             # m/s (surge)
float64 commanded_heading           # rad, map frame
float64 commanded_yaw_rate          # rad/s
float64 commanded_acceleration      # m/s^2 (schemes with a speed state) or 0
float64 commanded_steering          # rad (car followers) or 0

bool speed_saturated
bool yaw_rate_saturated
bool steering_saturated
bool distance_clamped               # d < d_min was clamped inside B^-1
bool heading_flip                   # c_bar_1 <= 0: heading command flipped by pi (divergence alarm)
bool leader_stale                   # reference pose older than the timeout: braking
bool input_rejected                 # this step's input was invalid and was ignored
bool safety_active                  # the collision-avoidance filter modified the command
float64 safety_correction           # norm of that modification (command units)
uint32 missed_inputs                # count since start of inputs rejected or missing
bool fault                          # the health monitor tripped: braking to rest, controller not stepped
string fault_reason                 # why (e.g. "leader-term estimate 5.9e+04 beyond 1000"), "" when healthy
uint32 fault_trips                  # count since start of health-monitor trips
