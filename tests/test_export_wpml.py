"""DJI WPML KMZ (``mission.kmz``), checked by readers of our own making and another's.

The KMZ is opened with :mod:`zipfile` and parsed with lxml against what DJI's Cloud API
documentation ("DJI WPML": Overview, Template.kml, Waylines.wpml, Common Elements) requires:
the archive layout, the namespaces, the required elements of ``template.kml`` and
``waylines.wpml`` and their enumerations; the lists below are written from that reference,
not taken from the writer. Each mission's photos are compared with its ``.plan``, read here as
plain JSON: count, positions (within 1 cm), heights in the declared height mode, headings and
gimbal pitches.

The second reader is ``djikmz`` 0.1.0. It has no KMZ reader, and its template reader
(``djikmz.model.kml.KML.from_xml``) cannot read a template that follows the reference: it
raises ``KeyError: 'gimbalPitchMode'`` on the reference's element of that name (djikmz writes
a ``wpml:globalGimbalPitchMode`` of its own). Its waypoint model (``djikmz.model.waypoint.
Waypoint.from_dict``, pydantic-validated) does read our template's ``Placemark`` elements, so
it is the second reader of every waypoint: position, heights, heading mode, the action group
and its actions.
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from lxml import etree

from avr_mission.cli import main
from avr_mission.config import Config, config_from_dict
from avr_mission.errors import ConfigError, MissionValidationError
from avr_mission.export import write_missions
from avr_mission.model import View
from tests.test_export_fixtures import look_at, make_config, ring_plan

KML = "http://www.opengis.net/kml/2.2"
WPML = "http://www.dji.com/wpmz/1.0.2"
NS = {"kml": KML, "wpml": WPML}
N_SEP_M = 47.3
SITES = {
    "relative": {
        "altitude_reference": "relative",
        "home_enu_m": [5.0, -3.0, 1.5],
        "geoid_separation_m": N_SEP_M,
    },
    "amsl": {
        "altitude_reference": "amsl",
        "home_enu_m": [-4.0, 2.0, 0.5],
        "geoid_separation_m": N_SEP_M,
        "origin_height_datum": "ellipsoid",
    },
}

# --- what the reference requires ("Is it required": Yes), page by page -----------------------
MISSION_CONFIG = [  # Template.kml / Waylines.wpml, Mission information
    "flyToWaylineMode",
    "finishAction",
    "exitOnRCLost",
    "takeOffSecurityHeight",
    "globalTransitionalSpeed",
    "droneInfo/wpml:droneEnumValue",
    "payloadInfo/wpml:payloadEnumValue",
    "payloadInfo/wpml:payloadPositionIndex",
]
WAYLINES_MISSION_CONFIG = ["globalRTHHeight"]  # Waylines.wpml only
TEMPLATE_FOLDER = [  # Template.kml: template common elements, waypoint flight template
    "templateType",
    "templateId",
    "autoFlightSpeed",
    "waylineCoordinateSysParam/wpml:coordinateMode",
    "waylineCoordinateSysParam/wpml:heightMode",
    "globalWaypointTurnMode",
    "gimbalPitchMode",
    "globalHeight",
    "globalWaypointHeadingParam/wpml:waypointHeadingMode",
    "globalWaypointHeadingParam/wpml:waypointHeadingPathMode",
    "payloadParam/wpml:payloadPositionIndex",
    "payloadParam/wpml:imageFormat",
]
WAYLINES_FOLDER = ["templateId", "waylineId", "autoFlightSpeed", "executeHeightMode"]
TEMPLATE_PLACEMARK = [
    "index",
    "useGlobalHeight",
    "useGlobalSpeed",
    "useGlobalHeadingParam",
    "useGlobalTurnParam",
]
WAYLINES_PLACEMARK = ["index", "executeHeight", "waypointTurnParam/wpml:waypointTurnMode"]
ENUMS = {
    "flyToWaylineMode": {"safely", "pointToPoint"},
    "finishAction": {"goHome", "noAction", "autoLand", "gotoFirstWaypoint"},
    "exitOnRCLost": {"goContinue", "executeLostAction"},
    "executeRCLostAction": {"goBack", "landing", "hover"},
    "templateType": {"waypoint", "mapping2d", "mapping3d", "mappingStrip"},
    "coordinateMode": {"WGS84"},
    "heightMode": {"EGM96", "relativeToStartPoint", "aboveGroundLevel", "realTimeFollowSurface"},
    "executeHeightMode": {"WGS84", "relativeToStartPoint", "realTimeFollowSurface"},
    "gimbalPitchMode": {"manual", "usePointSetting"},
    "waypointHeadingMode": {"followWayline", "manually", "fixed", "smoothTransition", "towardPOI"},
    "waypointHeadingPathMode": {"clockwise", "counterClockwise", "followBadArc"},
    "waypointTurnMode": {
        "coordinateTurn",
        "toPointAndStopWithDiscontinuityCurvature",
        "toPointAndStopWithContinuityCurvature",
        "toPointAndPassWithContinuityCurvature",
    },
    "actionGroupMode": {"sequence"},
    "actionTriggerType": {
        "reachPoint",
        "betweenAdjacentPoints",
        "multipleTiming",
        "multipleDistance",
    },
    "gimbalRotateMode": {"relativeAngle", "absoluteAngle"},
    "aircraftPathMode": {"clockwise", "counterClockwise"},
}
ACTION_PARAMS = {  # Common Elements, <wpml:actionActuatorFuncParam>, required per action
    "rotateYaw": ["aircraftHeading", "aircraftPathMode"],
    "gimbalRotate": [
        "payloadPositionIndex",
        "gimbalHeadingYawBase",
        "gimbalRotateMode",
        "gimbalPitchRotateEnable",
        "gimbalPitchRotateAngle",
        "gimbalRollRotateEnable",
        "gimbalRollRotateAngle",
        "gimbalYawRotateEnable",
        "gimbalYawRotateAngle",
        "gimbalRotateTimeEnable",
        "gimbalRotateTime",
    ],
    "hover": ["hoverTime"],
    "takePhoto": ["payloadPositionIndex", "fileSuffix", "useGlobalPayloadLensIndex"],
}
PITCH_RANGE_DEG = {  # Common Elements: orientedShoot (M30, M3E) and accurateShoot (M350 + H20)
    "m3e": (-90.0, 35.0),
    "m30": (-120.0, 45.0),
    "m350_h20": (-120.0, 45.0),
}


def _text(el: Any, path: str) -> str:
    found = el.find(f"wpml:{path}", NS)
    assert found is not None and found.text, f"missing wpml:{path}"
    return str(found.text).strip()


def _num(el: Any, path: str) -> float:
    return float(_text(el, path))


def _enum_ok(root: Any) -> None:
    for name, allowed in ENUMS.items():
        for el in root.iter(f"{{{WPML}}}{name}"):
            assert el.text in allowed, f"wpml:{name} = {el.text!r}"


def read_kmz(path: Path) -> dict[str, Any]:
    """Parse a KMZ with lxml, asserting what the reference requires; return what it says."""
    with zipfile.ZipFile(path) as z:
        # Overview: wpmz/template.kml and wpmz/waylines.wpml (res/ optional)
        assert {"wpmz/template.kml", "wpmz/waylines.wpml"} <= set(z.namelist())
        docs = {k: z.read(f"wpmz/{k}") for k in ("template.kml", "waylines.wpml")}
    out: dict[str, Any] = {}
    for key, data in docs.items():
        assert data.startswith(b'<?xml version="1.0" encoding="UTF-8"?>')
        root = etree.fromstring(data)
        assert root.tag == f"{{{KML}}}kml" and root.nsmap.get("wpml") == WPML
        (doc,) = root.findall("kml:Document", NS)
        mc = doc.find("wpml:missionConfig", NS)
        assert mc is not None
        template = key == "template.kml"
        for p in MISSION_CONFIG + ([] if template else WAYLINES_MISSION_CONFIG):
            _text(mc, p)
        if _text(mc, "exitOnRCLost") == "executeLostAction":
            _text(mc, "executeRCLostAction")
        if _text(mc, "droneInfo/wpml:droneEnumValue") == "67":
            _text(mc, "droneInfo/wpml:droneSubEnumValue")
        assert 2 <= _num(mc, "takeOffSecurityHeight") <= 1500
        assert 0 <= _num(mc, "globalTransitionalSpeed") <= 15
        (folder,) = doc.findall("kml:Folder", NS)
        for p in TEMPLATE_FOLDER if template else WAYLINES_FOLDER:
            _text(folder, p)
        _enum_ok(root)
        marks = folder.findall("kml:Placemark", NS)
        points = []
        group_ids = []
        for i, pm in enumerate(marks):
            for p in TEMPLATE_PLACEMARK if template else WAYLINES_PLACEMARK:
                _text(pm, p)
            assert int(_text(pm, "index")) == i  # from 0, monotonously and continuously
            lon, lat = (float(v) for v in pm.find("kml:Point/kml:coordinates", NS).text.split(","))
            pt: dict[str, Any] = {"lat": lat, "lon": lon}
            if template:
                if _text(pm, "useGlobalHeight") == "0":
                    pt["height"] = _num(pm, "height")
                    pt["ellipsoid"] = _num(pm, "ellipsoidHeight")
                if _text(pm, "useGlobalHeadingParam") == "0":
                    _text(pm, "waypointHeadingParam/wpml:waypointHeadingMode")
                    _text(pm, "waypointHeadingParam/wpml:waypointHeadingPathMode")
                if _text(pm, "useGlobalTurnParam") == "0":
                    _text(pm, "waypointTurnParam/wpml:waypointTurnMode")
            else:
                pt["height"] = _num(pm, "executeHeight")
                pt["turn"] = _text(pm, "waypointTurnParam/wpml:waypointTurnMode")
            pt["actions"] = []
            for g in pm.findall("wpml:actionGroup", NS):
                group_ids.append(int(_text(g, "actionGroupId")))
                assert int(_text(g, "actionGroupStartIndex")) == i
                assert int(_text(g, "actionGroupEndIndex")) == i
                assert _text(g, "actionGroupMode") == "sequence"
                assert _text(g, "actionTrigger/wpml:actionTriggerType") == "reachPoint"
                for k, a in enumerate(g.findall("wpml:action", NS)):
                    assert int(_text(a, "actionId")) == k
                    func = _text(a, "actionActuatorFunc")
                    par = a.find("wpml:actionActuatorFuncParam", NS)
                    assert par is not None
                    pt["actions"].append((func, {n: _text(par, n) for n in ACTION_PARAMS[func]}))
            points.append(pt)
        assert len(set(group_ids)) == len(group_ids)  # unique within the KMZ
        assert len(points) <= 65536  # wpml:index in [0, 65535]
        out[key] = {
            "mission": mc,
            "folder": folder,
            "points": points,
            "placemarks": marks,
            "text": data.decode("utf-8"),
        }
    assert len(out["template.kml"]["points"]) == len(out["waylines.wpml"]["points"])
    return out


def plan_json(path: Path) -> dict[str, Any]:
    """The .plan read as JSON: the flown positions (consecutive repeats as one) and, per
    photo, the NAV_WAYPOINT (lat, lon, alt, yaw) and gimbal pitch in force when it fires."""
    doc = json.loads(path.read_text())
    mission = doc["mission"]
    positions: list[tuple[float, float, float]] = []
    photos: list[dict[str, float]] = []
    wp: list[float] | None = None
    pitch = math.nan
    for it in mission["items"]:
        cmd, p = it["command"], it["params"]
        if cmd in (16, 22):  # NAV_WAYPOINT, NAV_TAKEOFF
            pos = (p[4], p[5], p[6])
            if not positions or pos != positions[-1]:
                positions.append(pos)
            if cmd == 16:
                wp = p
        elif cmd == 1000:  # DO_GIMBAL_MANAGER_PITCHYAW
            pitch = p[0]
        elif cmd == 2000 and wp is not None:  # IMAGE_START_CAPTURE
            photos.append({"lat": wp[4], "lon": wp[5], "alt": wp[6], "yaw": wp[3], "pitch": pitch})
    return {
        "positions": positions,
        "photos": photos,
        "home": mission["plannedHomePosition"],
        "relative": mission["globalPlanAltitudeMode"] == 1,
        "view_ids": doc["avrMission"]["photoViewIds"],
    }


def _horizontal_m(a: dict[str, float], lat: float, lon: float) -> float:
    dn = math.radians(lat - a["lat"]) * 6378137.0
    de = math.radians(lon - a["lon"]) * 6378137.0 * math.cos(math.radians(lat))
    return math.hypot(dn, de)


def assert_kmz_matches_plan(kmz: Path, plan_path: Path, cfg: Config) -> dict[str, Any]:
    """Every check of the KMZ against its .plan; returns the parsed KMZ."""
    k = read_kmz(kmz)
    q = plan_json(plan_path)
    n_sep = cfg.site.geoid_separation_m
    h_home = q["home"][2] + n_sep
    tpl, wl = k["template.kml"], k["waylines.wpml"]
    wanted_mode = "relativeToStartPoint" if q["relative"] else "EGM96"
    assert _text(tpl["folder"], "waylineCoordinateSysParam/wpml:heightMode") == wanted_mode
    wanted_exec = "relativeToStartPoint" if q["relative"] else "WGS84"
    assert _text(wl["folder"], "executeHeightMode") == wanted_exec
    # the wayline is the .plan's flown path, point for point
    assert len(wl["points"]) == len(q["positions"])
    for pt_t, pt_w, (lat, lon, alt) in zip(
        tpl["points"], wl["points"], q["positions"], strict=True
    ):
        ref = {"lat": lat, "lon": lon}
        assert _horizontal_m(ref, pt_t["lat"], pt_t["lon"]) < 0.01
        assert _horizontal_m(ref, pt_w["lat"], pt_w["lon"]) < 0.01
        assert pt_t["height"] == pytest.approx(alt, abs=0.01)  # the .plan's own reference
        ell = alt + (h_home if q["relative"] else n_sep)
        assert pt_t["ellipsoid"] == pytest.approx(ell, abs=0.01)
        assert pt_w["height"] == pytest.approx(alt if q["relative"] else ell, abs=0.01)
        assert pt_w["turn"] == "toPointAndStopWithDiscontinuityCurvature"  # stops at each
    # one photo per .plan photo, at its waypoint, with its heading and pitch
    for key in ("template.kml", "waylines.wpml"):
        shots = [pt for pt in k[key]["points"] if pt["actions"]]
        assert len(shots) == len(q["photos"])
        pitch_prev = 0.0
        for pt, ph, vid in zip(shots, q["photos"], q["view_ids"], strict=True):
            assert _horizontal_m(ph, pt["lat"], pt["lon"]) < 0.01
            funcs = [f for f, _ in pt["actions"]]
            assert funcs == ["rotateYaw", "gimbalRotate", "hover", "takePhoto"]
            yaw, gim, hover, photo = (par for _, par in pt["actions"])
            heading = float(yaw["aircraftHeading"])
            assert -180.0 <= heading <= 180.0
            assert (heading - ph["yaw"] + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1e-4)
            assert gim["gimbalPitchRotateEnable"] == "1"
            assert float(gim["gimbalPitchRotateAngle"]) == pytest.approx(ph["pitch"], abs=1e-4)
            lo, hi = PITCH_RANGE_DEG[cfg.dji.preset]
            assert lo <= ph["pitch"] <= hi
            # the gimbal is given the time its slew rate needs, then the aircraft hovers
            assert gim["gimbalRotateTimeEnable"] == "1"
            slew_s = abs(ph["pitch"] - pitch_prev) / cfg.gimbal.slew_rate_deg_s
            assert float(gim["gimbalRotateTime"]) >= slew_s - 1e-6
            assert float(hover["hoverTime"]) == cfg.dji.settle_s > 0
            assert photo["fileSuffix"] == f"view{vid}"
            pitch_prev = ph["pitch"]
    _check_with_djikmz(tpl, q)
    return k


def _check_with_djikmz(tpl: dict[str, Any], q: dict[str, Any]) -> None:
    """The second reader: djikmz's pydantic waypoint model on every template Placemark."""
    import xmltodict
    from djikmz.model.kml import KML as DjiKml
    from djikmz.model.waypoint import Waypoint

    with pytest.raises(KeyError, match="gimbalPitchMode"):  # see the module docstring
        DjiKml.from_xml(tpl["text"])
    doc = xmltodict.parse(tpl["text"], force_list=("Placemark", "wpml:action"))
    marks = doc["kml"]["Document"]["Folder"]["Placemark"]
    wps = [Waypoint.from_dict(m) for m in marks]
    assert [w.waypoint_id for w in wps] == list(range(len(wps)))
    shots = [w for w in wps if w.action_group is not None]
    assert len(shots) == len(q["photos"])
    for w, (lat, lon, alt) in zip(wps, q["positions"], strict=True):
        assert _horizontal_m({"lat": lat, "lon": lon}, w.latitude, w.longitude) < 0.01
        assert w.height == pytest.approx(alt, abs=0.01)
    for w, ph in zip(shots, q["photos"], strict=True):
        assert w.action_group is not None
        kinds = [
            str(getattr(a.action_type, "value", a.action_type)) for a in w.action_group.actions
        ]
        assert kinds == ["rotateYaw", "gimbalRotate", "hover", "takePhoto"]
        yaw, gim = w.action_group.actions[0], w.action_group.actions[1]
        turn = (float(yaw.aircraft_heading) - ph["yaw"] + 180.0) % 360.0 - 180.0
        assert turn == pytest.approx(0.0, abs=1e-4)
        assert float(gim.gimbal_pitch_rotate_angle) == pytest.approx(ph["pitch"], abs=1e-4)


@pytest.fixture(params=sorted(SITES))
def written(request: pytest.FixtureRequest, tmp_path: Path) -> tuple[Config, list[Path]]:
    cfg = make_config(site=SITES[request.param])
    paths = write_missions(ring_plan(cfg, n_views=16), cfg, tmp_path)
    return cfg, paths


def test_kmz_follows_the_reference_and_its_plan(written: tuple[Config, list[Path]]) -> None:
    cfg, paths = written
    kmz = next(p for p in paths if p.suffix == ".kmz")
    assert kmz.name == "mission.kmz"
    k = assert_kmz_matches_plan(kmz, kmz.with_suffix(".plan"), cfg)
    mc = k["waylines.wpml"]["mission"]
    # per mission, from [dji]: the M3E preset's enumeration values, speed, actions, heights
    assert _text(mc, "droneInfo/wpml:droneEnumValue") == "77"
    assert _text(mc, "droneInfo/wpml:droneSubEnumValue") == "0"
    assert _text(mc, "payloadInfo/wpml:payloadEnumValue") == "66"
    assert _text(mc, "finishAction") == "goHome"
    assert _text(mc, "exitOnRCLost") == "executeLostAction"
    assert _text(mc, "executeRCLostAction") == "goBack"
    assert _num(mc, "takeOffSecurityHeight") == cfg.mission.takeoff_altitude_m
    speed = cfg.planning.cruise_speed_m_s
    assert _num(k["waylines.wpml"]["folder"], "autoFlightSpeed") == speed
    assert _num(mc, "globalTransitionalSpeed") == speed
    # the return-to-home height clears the mission's highest waypoint
    heights = [p["ellipsoid"] for p in k["template.kml"]["points"]]
    q = plan_json(kmz.with_suffix(".plan"))
    top = max(heights) - (q["home"][2] + cfg.site.geoid_separation_m)
    assert _num(mc, "globalRTHHeight") >= top - 0.05
    # the same mission gives the same bytes
    again = write_missions(ring_plan(cfg, n_views=16), cfg, kmz.parent / "again")
    assert next(p for p in again if p.suffix == ".kmz").read_bytes() == kmz.read_bytes()


def test_split_missions_each_get_their_kmz(tmp_path: Path) -> None:
    cfg = make_config(
        mission={"flight_time_budget_s": 200.0, "battery_reserve_fraction": 0.25},
        dji={"preset": "m350_h20", "speed_m_s": 7.5, "finish_action": "autoLand"},
    )
    paths = write_missions(ring_plan(cfg, n_views=24, radius_m=60.0), cfg, tmp_path)
    plans = sorted(p for p in paths if p.suffix == ".plan")
    assert len(plans) >= 2
    kmzs = sorted(p for p in paths if p.suffix == ".kmz")
    assert [p.name for p in kmzs] == [f"mission_{i}.kmz" for i in range(1, len(plans) + 1)]
    total = 0
    for kmz in kmzs:
        k = assert_kmz_matches_plan(kmz, kmz.with_suffix(".plan"), cfg)
        mc = k["template.kml"]["mission"]
        assert _text(mc, "droneInfo/wpml:droneEnumValue") == "89"
        assert _text(mc, "payloadInfo/wpml:payloadEnumValue") == "42"
        assert _text(mc, "finishAction") == "autoLand"
        assert _num(k["template.kml"]["folder"], "autoFlightSpeed") == 7.5
        # takeOffRefPoint is listed for M30/M3E/M3D only
        assert mc.find("wpml:takeOffRefPoint", NS) is None
        total += len(plan_json(kmz.with_suffix(".plan"))["photos"])
    assert total == 25  # 24 ring views and the nadir one, each in exactly one mission


def test_a_pitch_past_the_presets_gimbal_is_refused_and_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The planner's gimbal allows +40 deg; the M3E's gimbal stops at +35 (orientedShoot)."""
    cfg = make_config(gimbal={"pitch_max_deg": 45.0})
    centre = np.array([40.0, 30.0, 20.0])
    pos = np.array([40.0, 10.0, 3.0])
    d = centre - pos
    up = float(np.degrees(np.arctan2(d[2], np.hypot(d[0], d[1]))))
    assert 35.0 < up < 45.0
    view = View(99, 0, (40.0, 10.0, 3.0), look_at(pos, centre))
    plan = ring_plan(cfg, n_views=6, extra_views=[view])
    out = tmp_path / "out"
    with pytest.raises(MissionValidationError) as exc:
        write_missions(plan, cfg, out)
    msg = str(exc.value)
    assert "mission.kmz: photo" in msg and "(view 99)" in msg and "[-90, 35]" in msg, msg
    assert "set gimbal.pitch_max_deg <= 35" in msg and "\n" not in msg
    assert not out.exists() or not any(out.iterdir())
    # through the CLI: exit 2, one line, nothing written
    plan_file = tmp_path / "plan.json"
    plan.write(plan_file)
    toml = tmp_path / "c.toml"
    toml.write_text("[gimbal]\npitch_max_deg = 45.0\n")
    out2 = tmp_path / "out2"
    assert main(["export", str(plan_file), "--config", str(toml), "--out", str(out2)]) == 2
    err = capsys.readouterr().err.strip()
    assert "[-90, 35]" in err and len(err.splitlines()) == 1, err
    assert not out2.exists() or not any(out2.iterdir())
    # the M30's gimbal reaches +45: the same plan is written
    m30 = make_config(gimbal={"pitch_max_deg": 45.0}, dji={"preset": "m30"})
    paths = write_missions(plan, m30, tmp_path / "m30")
    assert_kmz_matches_plan(tmp_path / "m30" / "mission.kmz", paths[0], m30)
    # a fleet without DJI aircraft: no KMZ, and neither its limits nor DJI's speed cap apply
    px4 = make_config(
        gimbal={"pitch_max_deg": 45.0}, planning={"cruise_speed_m_s": 20.0}, dji={"preset": "none"}
    )
    paths = write_missions(plan, px4, tmp_path / "px4")
    assert sorted(p.name for p in paths) == ["mission.kml", "mission.plan", "mission.waypoints"]
    assert sorted(p.name for p in (tmp_path / "px4").iterdir()) == [p.name for p in sorted(paths)]


@pytest.mark.parametrize(
    ("raw", "needle"),
    [
        ({"dji": {"preset": "phantom4"}}, "dji.preset: 'phantom4' is not one of"),
        ({"dji": {"speed_m_s": 16.0}}, "dji.speed_m_s = 16.0: must be in (0, 15]"),
        ({"planning": {"cruise_speed_m_s": 20.0}}, "dji.speed_m_s = 20.0 (from planning"),
        ({"dji": {"transitional_speed_m_s": 0.0}}, "dji.transitional_speed_m_s = 0.0"),
        ({"dji": {"takeoff_security_height_m": 1.0}}, "dji.takeoff_security_height_m = 1.0"),
        ({"mission": {"takeoff_altitude_m": 1.5}}, "(from mission.takeoff_altitude_m)"),
        ({"dji": {"finish_action": "land"}}, "dji.finish_action: 'land' is not one of"),
        ({"dji": {"rc_lost_action": "goHome"}}, "dji.rc_lost_action: 'goHome' is not one of"),
        ({"dji": {"payload_position_index": 3}}, "dji.payload_position_index = 3"),
        ({"dji": {"settle_s": 0.0}}, "dji.settle_s = 0.0"),
        ({"dji": {"lens": "wide,tele"}}, "dji.lens = 'wide,tele': 'tele' is not a lens"),
        ({"dji": {"drone_enum": 77}}, "dji.drone_enum: unknown key"),
    ],
)
def test_bad_dji_config_names_the_key(raw: dict[str, Any], needle: str) -> None:
    with pytest.raises(ConfigError) as exc:
        config_from_dict(raw, source="m.toml")
    msg = str(exc.value)
    assert msg.startswith("m.toml") and needle in msg and "\n" not in msg, msg


def test_bad_dji_config_exits_2_on_the_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mesh_path = tmp_path / "box.ply"
    trimesh.creation.box((10, 10, 10)).export(mesh_path)
    toml = tmp_path / "c.toml"
    toml.write_text('[dji]\npreset = "m3e"\nspeed_m_s = 25.0\n')
    out = tmp_path / "out"
    assert main(["plan", str(mesh_path), "--config", str(toml), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "dji.speed_m_s = 25.0" in err and len(err.splitlines()) == 1, err
    assert not out.exists() or not any(out.iterdir())


def _kmz_pairs(out: Path) -> list[Path]:
    """The KMZ files of an output folder, each beside its .plan of the same name."""
    kmzs = sorted(out.glob("mission*.kmz"))
    plans = sorted(out.glob("mission*.plan"))
    assert kmzs and [p.stem for p in kmzs] == [p.stem for p in plans]
    return kmzs


def test_plan_and_next_visit_write_the_kmz(tmp_path: Path) -> None:
    """``plan`` on a block, then ``next`` on a reconstruction whose photos are the plan's
    views on the south side (the scene of tests/test_nextvisit.py): both write a KMZ per .plan
    that agrees with it."""
    from avr_mission.config import load_config
    from avr_mission.model import Plan
    from tests.test_nextvisit import DENSE, _building, _config, _write_recon

    cfg_path = _config(tmp_path)
    cfg = load_config(cfg_path)
    mesh_path = tmp_path / "block.ply"
    building = _building()
    building.export(mesh_path)
    out = tmp_path / "plan"
    assert main(["plan", str(mesh_path), "--config", str(cfg_path), "--out", str(out)]) == 0
    for kmz in _kmz_pairs(out):
        assert_kmz_matches_plan(kmz, kmz.with_suffix(".plan"), cfg)

    views = Plan.read(out / "plan.json").views
    south = [v for v in views if v.look_enu[1] > -0.3]
    o = cfg.site
    origin = {
        "lat_deg": o.origin_latitude_deg,
        "lon_deg": o.origin_longitude_deg,
        "alt_amsl_m": o.origin_height_m,
    }
    density = np.full(len(building.faces), DENSE)
    recon = _write_recon(tmp_path / "r", building, density, [south], origin)
    nxt = tmp_path / "visit2"
    assert main(["next", str(recon), "--config", str(cfg_path), "--out", str(nxt)]) == 0
    assert json.loads((nxt / "next.json").read_text())["status"] == "planned"
    for kmz in _kmz_pairs(nxt):
        assert_kmz_matches_plan(kmz, kmz.with_suffix(".plan"), cfg)


def test_survey_writes_the_kmz(tmp_path: Path) -> None:
    area = Path(__file__).resolve().parents[1] / "missions" / "survey_area.geojson"
    toml = tmp_path / "c.toml"
    toml.write_text('[dji]\npreset = "m30"\n')
    out = tmp_path / "survey"
    assert (
        main(["survey", str(area), "--config", str(toml), "--altitude", "30", "--out", str(out)])
        == 0
    )
    cfg = config_from_dict({"dji": {"preset": "m30"}, "survey": {"altitude_m": 30.0}})
    for kmz in _kmz_pairs(out):
        k = assert_kmz_matches_plan(kmz, kmz.with_suffix(".plan"), cfg)
        mc = k["template.kml"]["mission"]
        assert _text(mc, "droneInfo/wpml:droneEnumValue") == "67"
        assert _text(mc, "payloadInfo/wpml:payloadEnumValue") == "52"
        # M30 is among the aircraft the reference lists wpml:takeOffRefPoint for
        lat, lon, h = (float(v) for v in _text(mc, "takeOffRefPoint").split(","))
        home = plan_json(kmz.with_suffix(".plan"))["home"]
        assert (lat, lon) == pytest.approx((home[0], home[1]), abs=1e-9)
        assert h == pytest.approx(home[2] + cfg.site.geoid_separation_m, abs=0.01)
