"""The main job: the whole loop in simulation on a bundled textured site (``avr-mission demo``)."""
