"""Running things: the `fleet` command line, scenario files, the in-process reference run and
run metrics. The process launcher for the Zenoh fleet will live here too."""
