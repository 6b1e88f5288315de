"""`envid bench`: one JSON object, one key per benchmark group.

GROUPS maps each key to "module:function"; the function takes no argument and returns a
JSON-serialisable value. Groups are imported only when run.
"""

GROUPS: dict[str, str] = {
    "identify_ms": "agent.bench.identify:run",
    "identify_classes_ms": "agent.bench.identify_classes:run",
    "envdb_ms": "agent.bench.envdb:run",
    "ekf_step_ms": "agent.bench.ekf:run",
    "association_ms": "agent.bench.association:run",
    "emulator": "agent.bench.emulator:run",
    "link": "agent.bench.link:run",
    "loop": "agent.bench.loop:run",
    "detect_ms": "agent.bench.detect:run",
    "detect_plain_ms": "agent.bench.detect_plain:run",
    "flood": "agent.bench.flood:run",
    "executors": "agent.bench.executors:run",
}
