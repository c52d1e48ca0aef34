from __future__ import annotations

import pytest

from inhand.common import keys
from inhand.common.errors import KeyNameError


def test_keys_are_built_from_names() -> None:
    assert keys.pins("gr2", "left") == "inhand/gr2/sensor/left/pins"
    assert keys.reference("m2", "thumb") == "inhand/m2/sensor/thumb/reference"
    assert keys.sensor_token("m2", "thumb") == "inhand/m2/sensor/thumb"
    assert keys.all_pins("gr2") == "inhand/gr2/sensor/*/pins"
    assert keys.hub_epoch("gr2") == "inhand/gr2/hub/epoch"
    assert keys.hub_servos("gr2") == "inhand/gr2/hub/servos"
    assert keys.sim_contact("gr2", "right") == "inhand/gr2/sim/contact/right"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "a*", "$x", "has space", "a?b", "#", "x" * 65, "ünï"])
def test_bad_names_are_refused(bad: str) -> None:
    with pytest.raises(KeyNameError, match="not a valid name"):
        keys.pins("rig", bad)
    with pytest.raises(KeyNameError):
        keys.hub_state(bad)


def test_sensor_of() -> None:
    assert keys.sensor_of("inhand/gr2/sensor/left/pins") == "left"
    assert keys.sensor_of("inhand/gr2/sensor/left") == "left"
    assert keys.sensor_of("inhand/gr2/hub/epoch") is None
    assert keys.sensor_of("other/gr2/sensor/left") is None


def test_a_trailing_newline_is_not_part_of_a_valid_name() -> None:
    # re's "$" also matches before a final "\n": names are checked whole.
    with pytest.raises(KeyNameError):
        keys.check_name("left\n")
