"""Running things: the `fleet` command line, the in-process reference run (`fleet sim`), the
fleet launcher over Zenoh (`fleet run`, on one machine or on `fleet host` daemons), metrics and
the checker, experiments, run folders, the live dashboard, recordings and figures."""
