"""What the robot and its world are: the descriptions that the method and the emulator share.

The robot profile (camera intrinsics, head kinematics, odometry noise, locomotion), the
camera model (pixels and joint angles to range and bearing), the motion model (odometry
increments and their covariance), the landmark palette, a world's true layout, and
`LandmarkMap`, the Gaussian map of one environment that mapping produces and matching
compares. Plain data and geometry on numpy; a description read from a config file comes
with its YAML loader, which reads the file through `agent.config_files`. It may import
the contracts (`agent.types`, `agent.errors`, `agent.config_files`) and nothing else of the
project, so the emulator can render what the robot would see without touching the method.
"""
