"""The scenario schema: what a run is, as typed frozen dataclasses (`spec`), read from plain data
by one parser per section (`parse`, `sections/`, on the key-path reader `reader`) and written
back (`serialise`); a scenario file and `--set` (`loading`); checks of where the robots start
and of a run's memory (`checks`); generated scenarios (`generators`). Geometry and graph helpers
live in `geometry` and `connectivity`; hard size limits in `limits`."""
