"""Joint-centre method codes: enums per joint, the names the reports write, the rule table."""

from __future__ import annotations

from pipeline.static import measures
from pipeline.static.measures import JOINTS, METHOD_CODES, METHODS, HipMethod, WristMethod
from pipeline.static.options import HIP_METHODS, LIMB_METHODS


def test_method_names_are_the_report_contract():
    # the codes are stored in ScaledSubjects.jc_method, the names written to joint_centers.csv
    assert METHODS == {
        "hip": ("bell", "davis", "harrington"),
        "knee": ("medial", "diameter", "ratio", "pig_kad", "pig_wand"),
        "ankle": ("medial", "diameter", "ratio", "pig_medial", "pig_kad", "pig_wand"),
        "shoulder": ("trunk", "arm_epicondyles", "arm_radius_ulna", "arm_wrist"),
        "elbow": ("medial", "axis"),
        "wrist": ("radius_ulna", "lat_med", "axis", "radius_axis"),
    }
    for joint, codes in METHOD_CODES.items():
        assert [int(m) for m in codes] == list(range(len(codes)))
        assert all(METHODS[joint][m] == m.name.lower() for m in codes)
    assert HipMethod["DAVIS"] == 1 and WristMethod.RADIUS_AXIS == 3
    assert HIP_METHODS == METHODS["hip"]  # the [static] hip_method choices
    # knee_method / ankle_method choose a family; every family's preference list is complete
    assert LIMB_METHODS == tuple(measures._KNEE_ORDER) == tuple(measures._ANKLE_ORDER)  # noqa: SLF001
    for order, codes in (
        (measures._KNEE_ORDER, METHOD_CODES["knee"]),
        (measures._ANKLE_ORDER, METHOD_CODES["ankle"]),
    ):  # noqa: SLF001
        assert set(order["pig"]) == set(codes) and set(order["simm"]) < set(codes)


def test_every_joint_has_a_rule_and_codes():
    assert {j for j, _ in JOINTS} == set(measures._RULES) == set(METHOD_CODES)  # noqa: SLF001
