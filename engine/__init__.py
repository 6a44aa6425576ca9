"""The in-process engine: the whole fleet stepped in one process (`fleet sim`, the reference that
every fleet run is checked against), and the metrics of a trajectory, whichever engine made it.

It imports the robot's law (agent/) and the world's kinematics and sensing (world/) and calls
them on arrays; the step rules both engines obey are in protocol/rules/. Nothing here does I/O
beyond what `fleet sim` asks for."""
