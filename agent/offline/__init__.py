"""Offline tools, never run on the robot: real datasets, evaluation suites, plots.

`mrclam` adapts the UTIAS MRCLAM landmark dataset (odometry and range-bearing sightings) to
the agent's typed messages; `evaluation` generates the suites of worlds and scores runs;
`plots` draws the paper's figures with matplotlib (the optional `plots` extra). They may import
the contracts, `agent.models`, `agent.method` and `agent.runtime`; the runtime and `drivers`
never import them.
"""
