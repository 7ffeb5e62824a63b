"""Photos in simulation: rendering a flight's photos from the site's true mesh.

``render`` (:func:`avr_mission.render.visit.render_visit`) turns a flight log and the true mesh
into a visit folder (``docs/CONTRACTS.md`` 1); the simulated camera's capture hook
(:class:`avr_mission.render.sink.PhotoSink`, ``fly --sitl --scene``) gives the same files while
flying. The surface detail texture is a simulation choice, made in
:mod:`avr_mission.render.shading`.
"""
