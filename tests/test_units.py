"""Command-line lengths in cm: one parser for every command's lists and single values."""

import pytest

from pinchbot.utils.units import cm_list_to_m, cm_to_m, numbers


def test_cm_lists_become_metres_and_missing_flags_stay_none():
    assert cm_list_to_m("5,6.25, 8", "--heights") == [0.05, 0.0625, 0.08]
    assert cm_list_to_m(None, "--heights") is None
    assert numbers("7,9.5", "--goals") == [7.0, 9.5]


@pytest.mark.parametrize(
    "text, words",
    [
        ("6,0.06", "0.06 would be under 1 cm"),
        ("six", "comma-separated numbers in cm"),
        (" , ", "at least one"),
    ],
)
def test_bad_cm_lists_are_one_sentence_naming_the_flag(text, words):
    with pytest.raises(ValueError, match=words) as e:
        cm_list_to_m(text, "--heights")
    assert str(e.value).startswith("--heights") and "\n" not in str(e.value)


def test_a_single_length_in_metres_is_refused_like_a_list():
    with pytest.raises(ValueError, match="look like metres"):
        cm_to_m([0.065], "--height-cm")
    assert cm_to_m([6.5], "--height-cm") == [0.065]
