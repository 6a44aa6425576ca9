"""Running things: the `fleet` command line (`cli.py`) over five parts: one fleet run (`run/`),
remote hosts (`hosts/`), secure runs (`security/`), what a run leaves and shows (`outputs/`),
and experiments with their checker (`experiments/`). The in-process engine and the metrics are
a floor below, in engine/."""
