"""Everything that touches the outside: the MAVLink link, cameras, the console port, the emulator.

Drivers turn bytes into the typed messages of `agent.types` and implement the interfaces of
`agent.ports`; they import the contracts (`agent.types`, `agent.ports`, `agent.errors`,
`agent.config_files`) and `firmware_proto`, never the agent's models, method, runtime or
offline tools. `drivers.emulator` may also use `agent.models` to render what the robot sees.
"""
