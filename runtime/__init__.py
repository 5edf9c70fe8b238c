"""Generic fleet runtime: clocks, loops, transports, faults, recording, hosting, CLI.

This package never imports ``robots``: applications are named by entry point
(group ``fleet.apps``) or by a ``"module:attr"`` string in the mission.
"""

__version__ = "0.1.0"
