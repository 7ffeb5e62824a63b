"""What the executor sends the vehicle before and between legs: its parameters and the missions.

- :func:`set_params` / :func:`restore_params`: ``flight.vehicle_params`` set openly for one
  flight (each change an event, kept in the report) and undone after it.
- :func:`upload_leg`: one leg's items, imported by MAVSDK from the ``.plan`` itself where the
  leg is the file (and checked against what the executor parsed), then uploaded.

Every call is bounded by the executor's ``bounded`` (a timeout naming what did not answer);
events go through its ``event``.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Awaitable, Callable
from typing import Protocol, TypeVar

from mavsdk.asyncio import MavsdkError

from avr_mission.errors import MissionValidationError, VehicleError
from avr_mission.flight.items import planned_photos
from avr_mission.flight.link import Link
from avr_mission.flight.mavitems import LegPlan, from_mavsdk, result_name, same_items, to_mavsdk

T = TypeVar("T")

COMMAND_TIMEOUT_S = 10.0
"""Longest wait for a vehicle's answer to one command or parameter request."""


class Bounded(Protocol):
    """``await bounded(what, timeout_s, coro)``: the coroutine's result, or a VehicleError
    naming ``what`` when it does not answer in time."""

    def __call__(self, what: str, timeout_s: float, coro: Awaitable[T]) -> Awaitable[T]: ...


Event = Callable[[str, str], None]
"""``event(kind, text)``: one entry of the flight log's ``/events``."""


async def set_params(
    link: Link,
    params: tuple[tuple[str, float], ...],
    changed: dict[str, tuple[float, float]],
    bounded: Bounded,
    event: Event,
) -> None:
    """Set each ``(name, value)`` the vehicle does not already have, recording
    ``changed[name] = (before, value)`` as each is made (for :func:`restore_params`, also
    when a later one is refused).

    Raises
    ------
    VehicleError
        When the vehicle refuses a parameter (unknown name, out of range).
    """
    for name, value in params:
        try:
            before = await bounded(
                f"reading {name}", COMMAND_TIMEOUT_S, link.param.get_param_float(name)
            )
            if before == value:
                event("param", f"{name} is already {value:g}")
                continue
            await bounded(
                f"setting {name}", COMMAND_TIMEOUT_S, link.param.set_param_float(name, value)
            )
        except MavsdkError as exc:
            raise VehicleError(
                f"flight.vehicle_params: the vehicle refused {name} = {value:g} "
                f"({result_name(exc)}); remove it from the config or check its name"
            ) from None
        changed[name] = (float(before), float(value))
        event("param", f"{name} {before:g} -> {value:g} for this flight (restored afterwards)")


async def restore_params(
    link: Link, changed: dict[str, tuple[float, float]], bounded: Bounded, event: Event
) -> None:
    """Put back what :func:`set_params` changed; a parameter that cannot be restored is a
    warning telling the pilot to set it by hand (the flight itself is over)."""
    for name, (before, value) in changed.items():
        try:
            await bounded(
                f"restoring {name}", COMMAND_TIMEOUT_S, link.param.set_param_float(name, before)
            )
            event("param", f"{name} {value:g} -> {before:g} (restored)")
        except (MavsdkError, VehicleError) as exc:
            event("warning", f"could not restore {name} to {before:g} ({exc}); set it by hand")


async def upload_leg(
    link: Link,
    leg: LegPlan,
    bounded: Bounded,
    timeout_s: float,
    status_hint: Callable[[], str],
) -> tuple[int, float]:
    """Upload ``leg`` and return (items uploaded, seconds it took).

    A leg read from a ``.plan`` (``leg.from_file``) is imported by MAVSDK's QGroundControl
    importer, so the vehicle gets what QGroundControl would send; the imported items must be
    the ones the executor parsed, and the leg's photos take the imported items' indices.

    Raises
    ------
    MissionValidationError
        When MAVSDK cannot import the file, or imports other items.
    VehicleError
        When the vehicle refuses the upload or does not finish it within ``timeout_s`` (the
        upload is then cancelled). ``status_hint()`` adds the vehicle's last status texts.
    """
    if leg.from_file is not None:
        try:
            imported = await link.mission_raw.import_qgroundcontrol_mission(str(leg.from_file))
        except MavsdkError as exc:
            raise MissionValidationError(
                f"{leg.from_file}: MAVSDK cannot import the plan ({result_name(exc)})"
            ) from None
        mav_items = list(imported.mission_items)
        uploaded = from_mavsdk(mav_items)
        same_items(uploaded, leg.items, leg.from_file)
        photos = planned_photos(
            uploaded,
            [p.view_id for p in leg.photos],  # type: ignore[misc]
            where=str(leg.from_file),
        )
        leg.photos = [
            p.__class__(**{**p.to_json(), "source_index": o.source_index})
            for p, o in zip(photos, leg.photos, strict=True)
        ]
    else:
        mav_items = to_mavsdk(leg.items)
    t0 = time.monotonic()
    try:
        upload = link.mission_raw.upload_mission(mav_items)
        await bounded(f"upload of {len(mav_items)} items", timeout_s, upload)
    except MavsdkError as exc:
        raise VehicleError(
            f"the vehicle refused the mission upload ({result_name(exc)}); "
            f"check the item count and the vehicle's mission limits{status_hint()}"
        ) from None
    except VehicleError:
        with contextlib.suppress(MavsdkError):
            await link.mission_raw.cancel_mission_upload()
        raise
    return len(mav_items), time.monotonic() - t0
