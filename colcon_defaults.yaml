# Workspace defaults for colcon (read by colcon-defaults, part of colcon-common-extensions).
# The repository root is itself a package (formation_ctrl), and colcon does not look inside a
# package for others, so msg_defs is named as a second base path: `colcon build` from the root
# then builds both, msg_defs first (formation_ctrl depends on it). msg_defs/tf2_msgs (a vendored
# tf2_msgs for the wheel-only .venv, built by scripts/setup_env.sh) has a COLCON_IGNORE.
build:
  base-paths: [".", "msg_defs"]
list:
  base-paths: [".", "msg_defs"]
test:
  base-paths: [".", "msg_defs"]
