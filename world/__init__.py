"""The world side: ground-truth unicycle kinematics, sensing and contact checks, pure.

`world.kinematics` integrates the unicycles exactly over a sampling period; `world.sensing`
computes what each robot senses (nearest obstacle point, or a simulated range finder);
`world.contacts` finds physical contacts. The world process (next issue) wraps these.
"""
