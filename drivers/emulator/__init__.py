"""The software robot: world, kinematics, camera, exploration, faults, and the firmware side of the link."""
