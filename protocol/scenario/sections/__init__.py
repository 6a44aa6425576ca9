"""One parser per section of a scenario: each reads its keys from the root `MappingReader`,
checks them, and returns the section's frozen dataclass (`protocol.scenario.spec`). Checks that
relate several sections live in `protocol.scenario.parse`, which calls these in file order."""
