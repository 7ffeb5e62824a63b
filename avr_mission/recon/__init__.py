"""Reconstruction from the photos of one or more visits (pycolmap), the new proxy mesh and
the evaluation against the true mesh.

- :mod:`~avr_mission.recon.visits`: visit folders (photos.json, photos/) read and checked
- :mod:`~avr_mission.recon.sfm`: SIFT, spatial matching, mapping, Sim3 to ENU, bundle adjustment
- :mod:`~avr_mission.recon.points`: the model's points as arrays, ``points.ply``
- :mod:`~avr_mission.recon.proxy`: ``proxy.ply`` (heightfield or screened Poisson) with evidence
- :mod:`~avr_mission.recon.reconstruct`: the ``reconstruct`` stage
- :mod:`~avr_mission.recon.evaluate`, :mod:`~avr_mission.recon.evalplot`: ``evaluate``
"""

import os

# pycolmap's OpenMP threads (its screened Poisson, among others) wait for work by spinning
# unless told otherwise: on a shared or busy machine they burn the cores other threads need.
# Measured on 2 shared cores (load average 9-13), Poisson depth 10 over 0.6 M points on 2
# threads: 105.7 s wall and 50.8 s of CPU spinning, 43.7 s and 20.3 s passive. libgomp reads
# this when pycolmap loads it, so it is set before any recon module imports pycolmap.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

REPORT_FORMAT = "avr-mission recon 1"
"""The ``format`` of ``report.json`` (kept here, where readers of the report need no pycolmap)."""
