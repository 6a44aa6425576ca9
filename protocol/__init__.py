"""What every process shares, each part built only on the ones listed before it:

- `protocol.scenario`: the scenario schema (typed frozen dataclasses, one parser per section with
  errors naming the key path, the round trip to plain data, YAML files and `--set`), built on
  the fault models of `faults/`;
- `protocol.wire`: the wire format (Zenoh key expressions, the versioned, authenticated
  messages, which steps and rounds a receiver accepts), which needs nothing of the project;
- `protocol.session`: the Zenoh session (the one module that touches Zenoh, its access rules
  and TLS files, a process's part of the scenario asked over it);
- `protocol.shell`: the process shell every fleet process runs in, and `protocol.atomic_files`:
  files written whole or not at all.
"""
