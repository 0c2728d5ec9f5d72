# What one vehicle's own range sensor sees: the relative positions of the other vehicles within
# its sensing radius, in its body frame (x forward, y left, z up; m), nearest first, without
# identities. Published by the simulated world per follower on /<vehicle>/neighbors.
std_msgs/Header header                 # stamp = the pose stamp of the same step; frame <vehicle>/base_link
geometry_msgs/Point[] positions        # m, body frame
