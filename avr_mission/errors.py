"""One exception root; each subclass says what was wrong, where, and what to do.

The CLI turns any :class:`AvrMissionError` into a one-line message on stderr and exit code 2.

Every error survives pickling, whatever its ``__init__`` takes, so that it crosses a process
boundary (a tile planned in a worker process or on a Dask worker) as itself: the root's
``__reduce__`` rebuilds it from its class, ``args`` and instance attributes without calling
``__init__`` again.
"""

from __future__ import annotations

from typing import Any


def _rebuild(cls: type[AvrMissionError], args: tuple[Any, ...], state: dict[str, Any]) -> Any:
    """The unpickled error: ``cls`` with ``args`` and ``state``, its ``__init__`` not called
    (a subclass's ``__init__`` may take other arguments than its message)."""
    exc = cls.__new__(cls, *args)
    exc.args = args
    exc.__dict__.update(state)
    return exc


class AvrMissionError(Exception):
    """Root of every error caused by user input or by the environment (not by a bug)."""

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild, (type(self), self.args, dict(self.__dict__)))


class MeshError(AvrMissionError):
    """The proxy mesh file is missing, unreadable, empty, degenerate or in the wrong units."""


class ConfigError(AvrMissionError):
    """The mission config has an unknown key, a wrong type or an impossible value."""


class PlanError(AvrMissionError):
    """The planner cannot produce a plan (nothing to cover, budget too small, ...)."""


class TileError(PlanError):
    """One tile of a tiled plan failed; the message names the tile and says why in one line.

    ``tile`` is the tile's folder name (``tiles/NNN``), ``cause`` the failed tile's error
    class name."""

    def __init__(self, tile: str, cause: BaseException) -> None:
        self.tile = tile
        """The failed tile's name (its folder under OUT/tiles/)."""
        self.cause = type(cause).__name__
        """The class name of the tile's own error."""
        first = str(cause).strip().splitlines()[0] if str(cause).strip() else self.cause
        done = "" if "nothing was written" in first else "; nothing was written"
        super().__init__(f"tile {tile}: {first}{done}")


class ClusterError(AvrMissionError):
    """The Dask cluster that plans the tiles cannot be reached, has no worker, or lost a tile
    to dying workers."""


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
