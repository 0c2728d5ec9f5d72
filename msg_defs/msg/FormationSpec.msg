# Formation specification of one follower relative to its reference.
#
# kind selects which fields are meaningful:
#   DISTANCE_BEARING (seed 000 §5.2): distance d (m) from the leader and bearing phi (rad) of the
#     follower->leader line of sight measured from the leader's heading; phi = 0 is straight behind,
#     phi > 0 behind-right, phi < 0 behind-left.
#   VIRTUAL_LEADER (seed 001): distance d (m) from VL1 and angle theta (rad, CCW) from the VL1->VL2
#     direction; elevation (rad) is used in 3-D only.
#   BODY_OFFSET (seed 000 §5.3): offset (m) of the follower in the leader's body frame
#     (x forward, y left, z up).
#   PATH_OFFSET: a slot on the leader's travelled path: offset.x = -(distance behind the leader
#     along its path) (m, <= 0), offset.y = lateral offset (m, left of the path's direction), as a
#     convoy takes a corner; on a straight path it is the BODY_OFFSET slot of the same offset.
uint8 DISTANCE_BEARING=0
uint8 VIRTUAL_LEADER=1
uint8 BODY_OFFSET=2
uint8 PATH_OFFSET=3

uint8 kind
string reference             # names of the reference vehicles, e.g. "leader" or "vl1,vl2"
float64 distance             # m
float64 bearing              # rad
float64 elevation            # rad (3-D virtual-leader formations only)
geometry_msgs/Vector3 offset # m, leader body frame (BODY_OFFSET) or along / across its path (PATH_OFFSET)
