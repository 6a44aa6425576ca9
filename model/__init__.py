"""The model every engine steps: unicycle kinematics, sensing, contacts, the control law and
the reference m(t), as pure functions, and their numba-compiled versions (`model.compiled`, the
only module here that imports numba or numpy at import time besides the array-level ones).

The robot process imports the law and the reference only (plain Python: neither numba nor
numpy); the world process, `fleet sim`'s engine and `fleet ros2-sim` step the same functions
compiled, so every engine evaluates the same floating-point operations in the same order.
"""
