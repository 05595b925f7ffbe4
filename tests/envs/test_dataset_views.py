"""Pretraining views: object views put objects in the frame more than uniformly random poses do."""

from __future__ import annotations

import numpy as np
import pytest

from mvfm.envs.procroom.dataset import render_views


def _object_pixels(frames) -> float:
    return float(np.mean([(f["semantic"] >= 4).mean() for f in frames]))  # ids 0-3: background, floor, wall, ceiling


def test_object_views_fill_the_frame_with_objects():
    kwargs = dict(room_ids=["bedroom_01", "kitchen_01"], num_views=24, frame_size_px=32, seed=0,
                  modalities=("semantic",), views_per_arrangement=12)
    uniform = list(render_views(**kwargs))
    objects = list(render_views(**kwargs, object_view_fraction=1.0))
    assert len(objects) == 24 and objects[0]["semantic"].shape == (32, 32)
    assert _object_pixels(objects) > 1.5 * _object_pixels(uniform), (_object_pixels(objects), _object_pixels(uniform))
    again = list(render_views(**kwargs, object_view_fraction=1.0))  # deterministic
    assert all(np.array_equal(a["semantic"], b["semantic"]) for a, b in zip(objects, again))


def test_object_view_fraction_is_checked():
    with pytest.raises(ValueError, match="object_view_fraction must be within"):
        next(render_views(["bedroom_01"], 1, 32, 0, ("semantic",), object_view_fraction=1.5))
