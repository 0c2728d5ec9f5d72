# Two unicycles go to their slots behind a leader driving straight (scheme tiny, installed from
# test/ext_scheme through the formation_ctrl.schemes entry point).
name: tiny_line
scheme: tiny
dt: 0.05          # s
t_start: 0.0      # s
t_end: 10.0       # s
leader: {name: leader, speed: 0.5}      # m/s along x from the origin
followers:        # offset: slot in the leader's body frame (m); initial: [x, y, heading] (map)
  - {name: t1, offset: [-1.0, 1.0], initial: [-2.0, 2.0, 0.3]}
  - {name: t2, offset: [-1.0, -1.0], initial: [-2.5, -1.5, -0.2]}
