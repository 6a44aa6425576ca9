"""One fleet run: the process specs, spawning them (locally, through the robot launcher, or on
remote hosts), the run loop that waits for them, starts, watches and stops them, holding a
lockstep run, the nemesis that injects process and network faults, and the run's live
history (`history.jsonl`)."""
