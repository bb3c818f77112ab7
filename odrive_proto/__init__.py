"""ODrive-style CANSimple protocol, sans-IO: the wheel motor controllers of retrofitted Scouts.

Owns: turning CANSimple messages into (arbitration id, payload, remote flag) and back.
Must never: import python-can, open a bus, read a clock, start a thread or log.
"""
