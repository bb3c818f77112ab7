"""The Nomadic Scout serial protocol, sans-IO: frames, codecs, messages, the state package.

Imports nothing of this project's other packages; never opens a port, sleeps, reads a clock,
starts a thread or logs.
"""

from firmware_proto.errors import *  # noqa: F401,F403
from firmware_proto.framing import Frame, FrameFinder, decode_frame, encode_frame  # noqa: F401
from firmware_proto.messages import (  # noqa: F401
    COMMANDS,
    REPLIES,
    STANDARD_SONAR_ORDER,
    MessageType,
    decode_command,
    decode_reply,
)
from firmware_proto.state import MotorStatus, ScoutState  # noqa: F401
