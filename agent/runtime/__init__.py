"""The agent as it runs on the robot: the pipeline, the fixed-rate loop, the console, the database.

`pipeline` turns inbound messages into map updates and identifications; `loop` runs it at a
fixed rate on an injected clock and link; `console_commands` is the console's command set
(the port itself is `drivers.console`); `envdb` is the environment database (SQLite) and
`map_yaml` the map file format; `settings` parses and validates the agent's configuration
(`configs/agent.yaml`). It may import the contracts, `agent.models` and `agent.method`; it
sees hardware only through the interfaces of `agent.ports`, never `drivers`.
"""
