"""scoutd as a system service: the pieces the daemon is assembled from.

Owns, one module each: ``config`` (the TOML file and its schema, checked before anything is
opened), ``notify`` (sd_notify and the watchdog pinger), ``logfmt`` (key=value lines for
journald), ``control_socket`` / ``control_client`` (the Unix socket scoutctl uses). Must never:
speak to the robot or decide motion; the daemon wires these to the runtime.
"""
