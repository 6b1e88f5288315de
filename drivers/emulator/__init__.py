"""The software robot: world, kinematics, camera, exploration, faults, and the firmware side of the link.

It stands behind the same link as real firmware and imports from `agent` only the contracts
and `agent.models` (world, robot profile, camera model, palette, angles), never the method or
the runtime. Modules, one job each:

- `robot`: true pose and reported odometry (the profile's error model, slip, walls).
- `head`: the pan/tilt scanning pattern.
- `sensors`: what the camera can see; the smart camera's noisy range/bearing observations.
- `camera`: renders frames (the vision side owns it).
- `exploration`: scripted waypoints, or "visit each landmark until all have been seen".
- `frame_faults`: dropped and corrupted frames (byte faults are `drivers.faults`).
- `firmware`: the firmware link on any transport, and the log of what the agent sends.
- `wire`: an in-memory transport pair for in-process runs.
- `clock`: simulated and real clocks (`agent.ports.Clock`).
- `scenario`: `EmulatorConfig` and its YAML loader.
- `runner`: `Emulator`, the main loop (`step(until_us)`, `run(duration_s)`, `on_wire(...)`).
"""
