"""The robot side: the paper's distributed control law, pure, and the robot process around it.

`model.law` (eqs. 2-4, 19-24, 32, 33 and the combined law of eq. (42) corrected so that
h = 0 gives back (32)/(33): docs/decisions.md D2, with the transition h(t), D4) and
`model.reference` (the leader's m(t)) are pure: no I/O, and nothing of the world simulator.
`agent.process` is the robot process (`fleet agent`, `python -m agent`) that runs them over
Zenoh, knowing only its own sensing and its neighbours' states; its two clocks
(`agent.clock`), noticing a thaw (`agent.thaw`) and the links' health it reports
(`agent.link_health`) beside it.
"""
