"""Remote hosts: the daemon (`fleet host`) that runs a run's processes on its machine, and the
orchestrator's client for it; both speak the request protocol of `daemon.py` over Zenoh
queries."""
