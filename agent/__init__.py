"""The robot side: the paper's distributed control law, pure and batched.

`agent.control_law` (eqs. 2-4, 19-24, 32, 33 and the corrected combined law of PAPER-NOTES 2),
`agent.transition` (h(t), PAPER-NOTES 4) and `agent.reference` (the leader's m(t)). Nothing here
does I/O or knows about the world simulator; the agent process (next issue) wraps these.
"""
