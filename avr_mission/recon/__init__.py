"""Reconstruction from the photos of one or more visits (pycolmap), the new proxy mesh and
the evaluation against the true mesh.

- :mod:`~avr_mission.recon.visits`: visit folders (photos.json, photos/) read and checked
- :mod:`~avr_mission.recon.sfm`: SIFT, spatial matching, mapping, Sim3 to ENU, bundle adjustment
- :mod:`~avr_mission.recon.points`: the model's points as arrays, ``points.ply``
- :mod:`~avr_mission.recon.proxy`: ``proxy.ply`` (heightfield or screened Poisson) with evidence
- :mod:`~avr_mission.recon.reconstruct`: the ``reconstruct`` stage
- :mod:`~avr_mission.recon.evaluate`, :mod:`~avr_mission.recon.evalplot`: ``evaluate``
"""

REPORT_FORMAT = "avr-mission recon 1"
"""The ``format`` of ``report.json`` (kept here, where readers of the report need no pycolmap)."""
