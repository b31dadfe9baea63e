"""A known frame convention can be given to the drr similarity by candidate name."""

import numpy as np
import pytest

from fluorotrack.registration.drr_similarity import INTENSITY_CANDIDATES, attenuation_candidates
from fluorotrack.registration.options import RegistrationOptions


@pytest.mark.parametrize("name", INTENSITY_CANDIDATES)
def test_a_named_candidate_is_used_alone(name):
    frame = np.array([[10, 200], [255, 0]], dtype=np.uint8)
    (only,) = attenuation_candidates(frame, name, full_scale=255.0)
    reference = dict(attenuation_candidates(frame, "auto", full_scale=255.0))
    assert only[0] == name
    np.testing.assert_array_equal(only[1], reference[name])


def test_named_modes_pass_the_options_check():
    assert RegistrationOptions(intensity="linear-dark").intensity == "linear-dark"
    with pytest.raises(Exception, match="intensity"):
        RegistrationOptions(intensity="dark")
