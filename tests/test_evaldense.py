"""``evaluate``'s dense figures: which true surface no camera can see from anywhere."""

from __future__ import annotations

import numpy as np
import trimesh

from avr_mission.raycast import SceneIndex
from avr_mission.recon.evaldense import enclosed_samples


def test_the_ground_under_a_closed_building_is_enclosed_and_the_open_ground_is_not() -> None:
    ground = trimesh.creation.box(extents=(30.0, 30.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    house = trimesh.creation.box(extents=(8.0, 6.0, 5.0))  # closed: walls, roof and floor
    house.apply_translation((0.0, 0.0, 2.5))
    canopy = trimesh.creation.box(extents=(6.0, 6.0, 0.3))  # open underneath
    canopy.apply_translation((10.0, 0.0, 4.0))
    scene = trimesh.util.concatenate([ground, house, canopy])
    index = SceneIndex(scene)
    up = np.array([0.0, 0.0, 1.0])
    samples = np.array(
        [
            [0.0, 0.0, 0.0],  # the ground under the house
            [2.0, 1.0, 0.0],  # the same
            [-10.0, -10.0, 0.0],  # open ground
            [10.0, 0.0, 0.0],  # under the open canopy: a camera beside it sees it
            [0.0, 0.0, 5.0],  # the roof
        ]
    )
    enclosed = enclosed_samples(index, samples, np.tile(up, (len(samples), 1)))
    assert enclosed.tolist() == [True, True, False, False, False]
