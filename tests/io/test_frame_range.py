import pytest

from fluorotrack.errors import InputError
from fluorotrack.io.frame_range import parse_frame_range


@pytest.mark.parametrize(("text", "expected"), [
    (None, range(10)), ("3", range(3, 4)), ("2:5", range(2, 5)), (":4", range(0, 4)),
    ("7:", range(7, 10)), ("5:99", range(5, 10)), ("-3:", range(7, 10)), (":-1", range(0, 9)),
    ("-4:-2", range(6, 8)),
])
def test_ranges(text, expected):
    assert parse_frame_range(text, 10) == expected


@pytest.mark.parametrize("bad", ["a:b", "1:2:3", "6:6", "12:", "10", "-1", "", "-1:4"])
def test_bad_ranges_name_the_option(bad):
    with pytest.raises(InputError, match="--frames"):
        parse_frame_range(bad, 10)
