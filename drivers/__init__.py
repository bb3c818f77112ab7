"""Hardware access: the Scout controller link (``drivers.scout``, ``drivers.link``) and the
operator's input devices (``drivers.joystick``, ``drivers.keyboard``).

Owns: turning the robot's and the operator's devices into typed calls and immutable readings.
Must never: decide what the robot should do; that is ``scoutd``'s. Nothing is imported here so
that using one driver never loads another's dependencies (evdev, pyserial).
"""
