"""The planning stage: proxy mesh -> adaptive viewing rectangles -> viewing grids -> safe tour.

Modules, in pipeline order: :mod:`avr` (k-means clusters, rectangles), :mod:`grid` (viewing
grids), :mod:`budget` (thinning to B), :mod:`repair` (views for deficient faces), :mod:`safety`
and :mod:`routing` (clearance, re-routing), :mod:`tour` (sweeps, MST, Euler tour),
:mod:`pipeline` (the ``plan`` stage as a list of these calls), :mod:`plot`, and :mod:`survey`
(the first visit's lawnmower).
"""
