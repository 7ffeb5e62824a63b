"""One exception root; each subclass says what was wrong, where, and what to do.

The CLI turns any :class:`AvrMissionError` into a one-line message on stderr and exit code 2.
"""


class AvrMissionError(Exception):
    """Root of every error caused by user input or by the environment (not by a bug)."""


class MeshError(AvrMissionError):
    """The proxy mesh file is missing, unreadable, empty, degenerate or in the wrong units."""


class ConfigError(AvrMissionError):
    """The mission config has an unknown key, a wrong type or an impossible value."""


class PlanError(AvrMissionError):
    """The planner cannot produce a plan (nothing to cover, budget too small, ...)."""


class MissionValidationError(AvrMissionError):
    """A mission failed a safety or format check; the message names the waypoint and rule."""


class MissionFormatError(AvrMissionError):
    """A mission file (.plan, .waypoints, KML, GeoJSON) cannot be read."""


class VehicleError(AvrMissionError):
    """The vehicle refused something (upload, arming, mode change) or never answered."""


class LinkLostError(VehicleError):
    """The MAVLink link to the vehicle was lost and did not come back in time."""


class FlightLogError(AvrMissionError):
    """A flight log (MCAP) cannot be written or read."""


class NextVisitError(AvrMissionError):
    """A reconstruction folder cannot be used to plan the next visit (missing or malformed
    proxy.ply, report.json or the visits' photos.json)."""


class VisitError(AvrMissionError):
    """A visit folder cannot be reconstructed: photos.json missing or malformed, no captures,
    missing photos or photos that do not match the manifest."""


class ReconstructionError(AvrMissionError):
    """A reconstruction failed (too few photos registered, alignment impossible) or a
    reconstruction folder is missing or malformed."""
