"""SPL for envs without path lengths, and room types of AI2-THOR floor plans."""

import math

from mvfm.evaluation.episodes import room_type_of
from mvfm.evaluation.metrics import EpisodeResult, summarize


def _result(success, spl_defined, l_m=1.0, p_m=1.0):
    return EpisodeResult(0, "gym", "gym", "", success, l_m, p_m, 0, 3, spl_defined=spl_defined)


def test_spl_undefined_is_nan_and_left_out_of_the_mean():
    s = summarize([_result(True, False), _result(False, False)])
    assert s.success_rate == 0.5 and math.isnan(s.spl)
    mixed = summarize([_result(True, True, 1.0, 2.0), _result(True, False)])
    assert mixed.spl == 0.5 and mixed.success_rate == 1.0


def test_room_type_of_floor_plans():
    assert room_type_of("kitchen_07") == "kitchen"
    assert room_type_of("FloorPlan1_physics") == "kitchen"
    assert room_type_of("FloorPlan305") == "bedroom"
    assert room_type_of("FloorPlan428") == "bathroom"
