"""The photo file: a JPEG with the EXIF and XMP tags that photogrammetry software reads.

EXIF (written with piexif): GPS latitude / longitude / altitude (AMSL, WGS-84) and the GPS time,
DateTimeOriginal with SubSecTimeOriginal and OffsetTimeOriginal (UTC), Make, Model, Software,
FocalLength, FocalLengthIn35mmFilm (from the sensor width, as OpenDroneMap reads it),
FocalPlaneX/YResolution (so COLMAP gets the focal length in pixels), image size. XMP: the
``drone-dji`` namespace as DJI drones write it (GimbalYaw/Pitch/RollDegree,
FlightYaw/Pitch/RollDegree, AbsoluteAltitude, RelativeAltitude, GpsLatitude, GpsLongitude), so
OpenDroneMap, Pix4D and COLMAP take the photo folder as it is.

The tags carry the *prior*: what the drone logged for the capture, as a real drone's camera
writes its own estimate. Nothing time-dependent goes in besides the capture time, so the bytes
depend only on the image and the tags.
"""

from __future__ import annotations

import datetime as dt
import io
import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import piexif
from numpy.typing import NDArray
from PIL import Image

MAKE = "avr-mission"
MODEL = "simulated camera"
"""EXIF Make / Model (what the simulated camera component reports in CAMERA_INFORMATION)."""
FILM_35MM_WIDTH_MM = 36.0


@dataclass(frozen=True)
class PhotoTags:
    """What goes into one photo's EXIF and XMP."""

    latitude_deg: float
    longitude_deg: float
    alt_amsl_m: float
    alt_rel_m: float
    t_utc_us: int
    """Capture time, microseconds since the Unix epoch (UTC)."""
    focal_mm: float
    sensor_width_mm: float
    camera_yaw_deg: float
    """Camera heading, degrees clockwise from north."""
    camera_pitch_deg: float
    """Negative = down."""
    camera_roll_deg: float
    vehicle_yaw_deg: float | None = None
    """Vehicle heading (FlightYawDegree), when known."""
    vehicle_pitch_deg: float | None = None
    vehicle_roll_deg: float | None = None
    software: str = MAKE


def _rational(value: float, denominator: int) -> tuple[int, int]:
    return (round(value * denominator), denominator)


def _dms(value_deg: float) -> tuple[tuple[int, int], tuple[int, int], tuple[int, int]]:
    """Degrees, minutes, seconds (1e-6 s resolution: about 0.03 mm on the ground)."""
    v = abs(value_deg)
    total_us = round(v * 3600 * 1_000_000)
    deg, rest = divmod(total_us, 3600 * 1_000_000)
    minutes, micro_s = divmod(rest, 60 * 1_000_000)
    return ((deg, 1), (minutes, 1), (micro_s, 1_000_000))


def _signed(value: float, digits: int = 2) -> str:
    return f"{value:+.{digits}f}"


def _wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def exif_bytes(tags: PhotoTags, width_px: int, height_px: int) -> bytes:
    """The EXIF block of one photo."""
    t = dt.datetime.fromtimestamp(tags.t_utc_us / 1e6, tz=dt.UTC)
    stamp = t.strftime("%Y:%m:%d %H:%M:%S")
    subsec = f"{t.microsecond // 1000:03d}"
    f35 = round(tags.focal_mm * FILM_35MM_WIDTH_MM / tags.sensor_width_mm)
    px_per_cm = Fraction(width_px * 10, 1) / Fraction(tags.sensor_width_mm).limit_denominator(10000)
    sensor_h_mm = tags.sensor_width_mm * height_px / width_px
    py_per_cm = Fraction(height_px * 10, 1) / Fraction(sensor_h_mm).limit_denominator(10000)
    zeroth = {
        piexif.ImageIFD.Make: MAKE,
        piexif.ImageIFD.Model: MODEL,
        piexif.ImageIFD.Software: tags.software,
        piexif.ImageIFD.ImageWidth: width_px,
        piexif.ImageIFD.ImageLength: height_px,
        piexif.ImageIFD.DateTime: stamp,
        piexif.ImageIFD.Orientation: 1,
    }
    exif = {
        piexif.ExifIFD.DateTimeOriginal: stamp,
        piexif.ExifIFD.DateTimeDigitized: stamp,
        piexif.ExifIFD.SubSecTimeOriginal: subsec,
        piexif.ExifIFD.SubSecTimeDigitized: subsec,
        piexif.ExifIFD.OffsetTimeOriginal: "+00:00",
        piexif.ExifIFD.FocalLength: _rational(tags.focal_mm, 1000),
        piexif.ExifIFD.FocalLengthIn35mmFilm: f35,
        piexif.ExifIFD.FocalPlaneXResolution: (px_per_cm.numerator, px_per_cm.denominator),
        piexif.ExifIFD.FocalPlaneYResolution: (py_per_cm.numerator, py_per_cm.denominator),
        piexif.ExifIFD.FocalPlaneResolutionUnit: 3,  # centimetres
        piexif.ExifIFD.PixelXDimension: width_px,
        piexif.ExifIFD.PixelYDimension: height_px,
        piexif.ExifIFD.ColorSpace: 1,
    }
    alt = tags.alt_amsl_m
    gps = {
        piexif.GPSIFD.GPSVersionID: (2, 3, 0, 0),
        piexif.GPSIFD.GPSLatitudeRef: "N" if tags.latitude_deg >= 0 else "S",
        piexif.GPSIFD.GPSLatitude: _dms(tags.latitude_deg),
        piexif.GPSIFD.GPSLongitudeRef: "E" if tags.longitude_deg >= 0 else "W",
        piexif.GPSIFD.GPSLongitude: _dms(tags.longitude_deg),
        piexif.GPSIFD.GPSAltitudeRef: 0 if alt >= 0 else 1,
        piexif.GPSIFD.GPSAltitude: _rational(abs(alt), 1000),
        piexif.GPSIFD.GPSMapDatum: "WGS-84",
        piexif.GPSIFD.GPSTimeStamp: (
            (t.hour, 1),
            (t.minute, 1),
            (t.second * 1000 + t.microsecond // 1000, 1000),
        ),
        piexif.GPSIFD.GPSDateStamp: t.strftime("%Y:%m:%d"),
    }
    return bytes(piexif.dump({"0th": zeroth, "Exif": exif, "GPS": gps, "1st": {}}))


def xmp_packet(tags: PhotoTags) -> bytes:
    """The XMP packet with the ``drone-dji`` attitude tags (angles as DJI writes them)."""

    attrs = {
        "tiff:Make": MAKE,
        "tiff:Model": MODEL,
        "drone-dji:GpsLatitude": f"{tags.latitude_deg:+.9f}",
        "drone-dji:GpsLongitude": f"{tags.longitude_deg:+.9f}",
        "drone-dji:AbsoluteAltitude": _signed(tags.alt_amsl_m, 3),
        "drone-dji:RelativeAltitude": _signed(tags.alt_rel_m, 3),
        "drone-dji:GimbalRollDegree": _signed(tags.camera_roll_deg),
        "drone-dji:GimbalYawDegree": _signed(_wrap180(tags.camera_yaw_deg)),
        "drone-dji:GimbalPitchDegree": _signed(tags.camera_pitch_deg),
    }
    # the vehicle's attitude only where it is known (never a made-up 0)
    for key, value in (
        ("FlightYawDegree", tags.vehicle_yaw_deg),
        ("FlightPitchDegree", tags.vehicle_pitch_deg),
        ("FlightRollDegree", tags.vehicle_roll_deg),
    ):
        if value is not None and math.isfinite(value):
            attrs[f"drone-dji:{key}"] = _signed(_wrap180(value))
    body = "\n   ".join(f'{k}="{v}"' for k, v in attrs.items())
    text = (
        '<?xpacket begin="\ufeff" id="W5M0MpCehiHzreSzNTczkc9d"?>\n'
        '<x:xmpmeta xmlns:x="adobe:ns:meta/">\n'
        ' <rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#">\n'
        '  <rdf:Description rdf:about=""\n'
        '   xmlns:tiff="http://ns.adobe.com/tiff/1.0/"\n'
        '   xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/"\n'
        f"   {body}/>\n"
        " </rdf:RDF>\n"
        "</x:xmpmeta>\n"
        '<?xpacket end="w"?>'
    )
    return text.encode("utf-8")


def jpeg_bytes(rgb: NDArray[np.uint8], tags: PhotoTags, quality: int) -> bytes:
    """The JPEG file of one photo, with its EXIF and XMP."""
    h, w = rgb.shape[:2]
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgb), "RGB").save(
        buf,
        format="JPEG",
        quality=quality,
        subsampling=0,
        exif=exif_bytes(tags, w, h),
        xmp=xmp_packet(tags),
    )
    return buf.getvalue()


def preview_jpeg(rgb: NDArray[np.uint8], width_px: int, quality: int = 80) -> bytes:
    """A downscaled JPEG (no tags), for the MCAP's ``foxglove.CompressedImage``."""
    img = Image.fromarray(np.ascontiguousarray(rgb), "RGB")
    if width_px < img.width:
        height = max(1, round(img.height * width_px / img.width))
        img = img.resize((width_px, height), Image.Resampling.BILINEAR)
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=quality)
    return buf.getvalue()
