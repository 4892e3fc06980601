"""The plant: rigid body, propellers, motors, battery, servos, airfoils, wing strips, atmosphere,
wind, ground contact and the vehicle that assembles them.

Pure and compiled, no I/O beyond reading parameter files: the same ``derivative(t, x, u, params)``
serves the fixed-rate loop, trim, linearisation and controller design.
"""
