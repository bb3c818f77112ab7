"""The installed software's version, as recordings, bundles and ``--version`` state it.

Owns: that one lookup. Must never: import anything of ours (every layer may ask it).
"""

from __future__ import annotations

from importlib import metadata


def software_version() -> str:
    try:
        return metadata.version("superscout")
    except metadata.PackageNotFoundError:
        return "0+unknown"
