"""The world side: ground-truth unicycle kinematics, sensing and contact checks, and the world
process around them.

`model.kinematics` integrates the unicycles exactly over a sampling period; `model.sensing`
computes what each robot senses (nearest obstacle point, or a simulated range finder);
`model.contacts` finds physical contacts; these are pure. `model.compiled` compiles the same
scalar functions with numba (the only module importing numba). `world.process` is the world
process (`fleet world`, `python -m world`): it integrates the robots' commands, publishes their
sensing, carries out the scenario's process events with the orchestrator and records the run.
"""
