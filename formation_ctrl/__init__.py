"""formation_ctrl: decentralized formation control of unmanned vehicles (ROS 2 Jazzy).

The control math in this package (everything outside ``formation_ctrl.nodes`` and
``formation_ctrl.cli``) is ROS-free: plain numpy, importable without rclpy.
"""

__version__ = "0.1.0"
