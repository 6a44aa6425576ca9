"""The rules every engine must agree on: the robot process, the world process and the in-process
engine (`fleet sim`) all call these, so a rule is written once and the engines cannot drift.

Pure: no I/O, no clocks read, no transport. `control_point` and `trajectory` are the shared
geometry and recording schema; `steps` turns scenario times into steps; `membership` is who
takes part in a step, the loss policy and what a rejoining robot remembers; `inputs` is which
messages a receiver holds for step k, one class per clock.
"""
