"""The control laws shipped, each a plug-in of `model.law`'s contract (`controller.law`):
`paper.robot_command` (the default: the smooth transition h(t)) and
`hard_switch.robot_command` (the hierarchical law it improves on: the avoidance task switched
on and off at once, so velocities jump)."""
