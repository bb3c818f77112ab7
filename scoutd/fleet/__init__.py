"""The fleet: several Scouts and one workstation over Eclipse Zenoh, peer to peer.

Owns: the key expressions under ``superscout/<robot>/...`` (``keys``), turning the ``[fleet]``
section into a Zenoh configuration (``config``), the robot side (``robot.FleetNode``: status,
events, requests, live state, queryable files, model installs), the workstation side
(``workstation.FleetClient``: status, watch, requests, pull, push) and chunked file transfer
with sha256 (``transfer``). Must never: run on the control loop's thread, block a tick or a
recording, decide what the robot does (it only hands commands to callbacks the runtime gives
it), or delete anything on a robot.
"""
