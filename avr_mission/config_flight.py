"""The flight's config tables: ``[gimbal]``, ``[mission]``, ``[survey]``, ``[flight]`` and
``[sim]``.

Part of :mod:`avr_mission.config` (which loads and validates them with the rest); kept apart
so each module stays one concept: these tables configure the mission files, the executor and
the simulated vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class GimbalConfig:
    """Limits of the camera gimbal."""

    pitch_min_deg: float = -90.0
    """Lowest pitch in degrees (negative = down)."""
    pitch_max_deg: float = 30.0
    """Highest pitch in degrees (positive = up)."""
    yaw_min_deg: float = -180.0
    """Gimbal yaw limit relative to the vehicle nose, degrees."""
    yaw_max_deg: float = 180.0
    """Gimbal yaw limit relative to the vehicle nose, degrees."""
    slew_rate_deg_s: float = 60.0
    """Gimbal slew rate in deg/s, used to size the settle time at each view."""
    gimbal_device_id: int = 0
    """Gimbal device id in MAVLink gimbal commands (0 = all / primary)."""


@dataclass(frozen=True)
class MissionConfig:
    """How the tour becomes mission items."""

    hold_s: float = 1.0
    """Hold time at every view waypoint in seconds, so vehicle and gimbal settle."""
    acceptance_radius_m: float = 0.5
    """Waypoint acceptance radius in metres."""
    takeoff_altitude_m: float = 10.0
    """Take-off altitude above home in metres."""
    capture_delay_s: float = 0.5
    """Delay after each photo item before the next view's gimbal command, seconds. PX4 fires
    the trigger 4-52 ms (rarely 0.36 s) after the item but runs the following DO items at
    once, so without it the photo would be taken while the gimbal turns to the next view."""
    rtl_delay_s: float = 1.0
    """Delay before return to launch (PX4 drops a photo directly before RTL)."""
    flight_time_budget_s: float = 1200.0
    """Longest flight in seconds; longer missions are split, each from and to home."""
    battery_reserve_fraction: float = 0.2
    """Share of the flight-time budget kept in reserve when splitting."""
    max_items: int = 65535
    """Largest mission item count accepted (MAVLink's uint16 seq)."""
    climb_speed_m_s: float = 3.0
    """Vertical climb speed in m/s for the flight-time estimate (PX4 MPC_Z_VEL_MAX_UP), also
    used for the take-off climb."""
    descent_speed_m_s: float = 1.0
    """Vertical descent speed in m/s for the flight-time estimate (PX4 MPC_Z_VEL_MAX_DN), also
    used for the landing at the end of return to launch."""
    accel_m_s2: float = 3.0
    """Horizontal acceleration in m/s^2 for the flight-time estimate (the vehicle's
    MPC_ACC_HOR; PX4's default is 3): every waypoint is flown as a stop."""


@dataclass(frozen=True)
class SurveyConfig:
    """The first visit: a lawnmower (zig-zag) survey."""

    altitude_m: float | None = None
    """Survey altitude above home in metres; from ``gsd_cm`` when not given."""
    gsd_cm: float | None = None
    """Target ground sampling distance in cm/pixel at the ground (z = 0)."""
    front_overlap: float = 0.8
    """Forward overlap between consecutive photos (0..1)."""
    side_overlap: float = 0.7
    """Overlap between adjacent lines (0..1)."""
    pitch_deg: float = -90.0
    """Gimbal pitch for every photo (-90 = nadir)."""
    cross_hatch: bool = False
    """Fly a second pass at 90 degrees to the first."""
    line_angle_deg: float | None = None
    """Heading of the survey lines, degrees clockwise from north; default along the longest
    side of the area's minimum rotated rectangle."""
    margin_m: float = 0.0
    """Extend the area by this many metres on every side."""


@dataclass(frozen=True)
class FlightConfig:
    """The MAVSDK executor."""

    connect_url: str = "udpin://0.0.0.0:14540"
    """MAVSDK connection URL (udpin://, udpout://, tcp://, serial://)."""
    connect_timeout_s: float = 30.0
    """How long to wait for an autopilot heartbeat."""
    health_timeout_s: float = 120.0
    """How long to wait for global position and home to be OK."""
    upload_timeout_s: float = 60.0
    """How long a mission upload may take."""
    link_loss_timeout_s: float = 30.0
    """After this long without link the executor commands RTL once the link returns."""
    low_battery_percent: float = 20.0
    """At or below this remaining battery the executor returns to launch."""
    capture_tolerance_m: float = 1.0
    """A capture further than this from its planned position counts as missed."""
    vehicle_params: tuple[tuple[str, float], ...] = (("MIS_YAW_ERR", 1.0), ("MIS_YAW_TMT", -1.0))
    """PX4 parameters the executor sets for the flight and restores afterwards, as [name, value]
    pairs (REAL32 parameters). The defaults make PX4 v1.15 settle the heading before a photo:
    it accepts a waypoint's heading within MIS_YAW_ERR (12 deg by default, which the recorded
    flight shows photos taken up to 14 deg off, still turning), but only while MIS_YAW_TMT is
    off (-1): with a timeout set, PX4 accepts every heading it does not force at once
    (mission_block.cpp, is_mission_item_reached_or_completed: "if timeout is set ... we
    ignore not forced headings"; a mission waypoint's never is), so MIS_YAW_TMT = 10 let a
    photo fire 36 deg off its heading. A heading that never comes within MIS_YAW_ERR holds
    the leg until the executor's leg deadline returns the vehicle.
    Every change is logged in /events and listed in the summary. Empty: change nothing."""
    home_mismatch_limit_m: float = 10.0
    """The executor refuses to fly when the home the vehicle reports is further than this
    (horizontally, metres) from the mission's plannedHomePosition."""
    retake: bool = True
    """Re-fly missing or misplaced photos before landing."""
    pose_log_rate_hz: float = 10.0
    """Rate of pose messages in the flight log."""


@dataclass(frozen=True)
class SimConfig:
    """The simulated PX4 vehicle (``fly --sitl``)."""

    speed_factor: float = 10.0
    """Simulated seconds per wall-clock second."""
    max_speed_m_s: float = 12.0
    """Horizontal speed limit in m/s."""
    max_climb_m_s: float = 3.0
    """Vertical speed limit in m/s."""
    max_accel_m_s2: float = 4.0
    """Acceleration limit in m/s^2."""
    max_yaw_rate_deg_s: float = 60.0
    """Yaw-rate limit in deg/s."""
    gimbal_slew_deg_s: float = 90.0
    """Gimbal slew rate in deg/s (real PX4 SITL jumps; a real gimbal slews)."""
    battery_capacity_s: float = 1800.0
    """Hover endurance on a full battery in seconds."""
    wind_m_s: tuple[float, float] = (0.0, 0.0)
    """Steady wind (east, north) in m/s."""
    gps_noise_m: float = 0.1
    """Standard deviation of the estimator's horizontal position error in metres (a
    Gauss-Markov process, 5 s correlation; the vehicle flies its estimate). With the velocity
    error below, 0.1 spreads the horizontal error at the trigger as recorded with PX4 SIH
    (median 0.27 m, p90 0.43 m; simulated 0.29-0.32 m and 0.46-0.50 m)."""
    velocity_bias_m_s: float = 0.2
    """Standard deviation of the estimator's horizontal velocity error in m/s (a Gauss-Markov
    process of ``velocity_bias_tau_s``). The velocity loop holds the estimate, so the vehicle
    drifts by the error and the position loop pulls it back at MPC_XY_TRAJ_P: a waypoint's
    0.5 m acceptance radius can take seconds to reach. In the recording the estimated position
    moves against the estimated velocity at 0.20-0.26 m/s (std per axis, ~3 s correlation),
    and 12 % of the photos came more than 8 s after the one before; with 0 the simulated
    vehicle flew that mission 15 % faster than PX4 (1210 s against 1423 s)."""
    velocity_bias_tau_s: float = 3.0
    """Correlation time of the velocity error, seconds."""
    climb_bias_m_s: float = 0.11
    """Standard deviation of the estimator's vertical velocity error in m/s (a Gauss-Markov
    process of ``climb_bias_tau_s``): the vehicle holds a biased climb rate, so its altitude
    wanders about the setpoint. In the recording the estimated altitude moves against the
    estimated climb rate at 0.11 m/s (std), correlated over ~5 s (0.66 at 3 s, 0.43 at 5 s),
    and the photos' height scatters 0.17 m; with 0 the simulated photos sat within 0.004 m."""
    climb_bias_tau_s: float = 5.0
    """Correlation time of the vertical velocity error, seconds."""
    home_alt_noise_m: float = 0.5
    """Standard deviation of the home altitude PX4 sets (continually while disarmed, then at
    arming and at take-off) from its noisy GPS altitude, metres; 0.5 as recorded with PX4 SIH.
    Relative-altitude items are flown against that home."""
    home_horizontal_noise_m: float = 0.2
    """Standard deviation of the home's horizontal position, metres (0.2 as recorded)."""
    seed: int = 0
    """Seed of the simulator's noise (position, home, trigger timing)."""
