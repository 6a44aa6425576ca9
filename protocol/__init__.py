"""What every process shares: the scenario schema (`protocol.scenario`, typed frozen
dataclasses that serialise to plain dicts so a scenario can be sent to robots on other
machines; `scenario_file` for YAML and `--set`), the Zenoh key expressions (`protocol.keys`), the
versioned, authenticated wire messages (`protocol.messages`), which steps and rounds a receiver
accepts (`protocol.admission`), the one module that touches Zenoh (`protocol.transport`), what
every process shell shares (`protocol.shell`) and files written whole or not at all
(`protocol.atomic_files`).
"""
