"""Every AvrMissionError survives pickling: errors cross process boundaries (pool, Dask)."""

from __future__ import annotations

import importlib
import pickle
import pkgutil
from collections.abc import Callable, Iterator

import pytest

import avr_mission
from avr_mission.errors import AvrMissionError


def _import_everything() -> None:
    for info in pkgutil.walk_packages(avr_mission.__path__, "avr_mission."):
        importlib.import_module(info.name)


def _subclasses(cls: type[AvrMissionError]) -> Iterator[type[AvrMissionError]]:
    for sub in cls.__subclasses__():
        yield sub
        yield from _subclasses(sub)


def _samples() -> dict[str, Callable[[], AvrMissionError]]:
    """One instance of each class whose ``__init__`` takes more than a message."""
    from avr_mission.errors import TileError
    from avr_mission.export.validate import MissionChecksFailed, Violation
    from avr_mission.units import MeshUnitsError

    return {
        "MissionChecksFailed": lambda: MissionChecksFailed(
            "mission_2.plan",
            [
                Violation("item_count", "40 items exceed mission.max_items 12"),
                Violation("altitude", "altitude 130.2 m above max_altitude_m 120", 7, 3),
            ],
        ),
        "MeshUnitsError": lambda: MeshUnitsError("site.ply looks like mm", "mm", 0.001),
        "TileError": lambda: TileError("004", ValueError("no clear take-off spot")),
    }


_import_everything()
CLASSES = sorted({c for c in _subclasses(AvrMissionError)}, key=lambda c: c.__qualname__)


def test_every_module_is_walked() -> None:
    names = {c.__name__ for c in CLASSES}
    assert {"MissionChecksFailed", "PlanMemoryError", "MeshUnitsError", "SceneError"} <= names


@pytest.mark.parametrize("cls", [AvrMissionError, *CLASSES], ids=lambda c: c.__name__)
def test_error_round_trips_through_pickle(cls: type[AvrMissionError]) -> None:
    samples = _samples()
    own_init = [b for b in cls.__mro__ if issubclass(b, AvrMissionError) and "__init__" in vars(b)]
    if own_init:
        # a class with its own __init__ must have a sample here, so that it is covered
        assert cls.__name__ in samples, f"add a sample of {cls.__name__} to _samples()"
        exc = samples[cls.__name__]()
    else:
        exc = cls("site.ply: something was wrong; do this")
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is cls
    assert back.args == exc.args
    assert str(back) == str(exc)
    assert vars(back) == vars(exc)
