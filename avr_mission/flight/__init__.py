"""Flying a mission: the MAVSDK executor, the MCAP flight log and its replay."""

from avr_mission.flight.fly import FlightResult, fly
from avr_mission.flight.replay import Timeline, load_timeline, replay, summarize

__all__ = ["FlightResult", "Timeline", "fly", "load_timeline", "replay", "summarize"]
