"""Shared schemas that every process reads.

Today: the scenario schema (`protocol.scenario`), typed frozen dataclasses that serialise to plain
dicts so a scenario can be sent to robots on other machines. The Zenoh key-expression scheme and
the versioned wire messages of the fleet will live here too (`protocol.keys`, `protocol.messages`).
"""
