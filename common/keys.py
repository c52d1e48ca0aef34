"""Every Zenoh key expression inhand uses, built in one place from validated names.

Layout (``<rig>`` and ``<sensor>`` are validated names)::

    inhand/<rig>/sensor/<sensor>/pins        PinFrame stream
    inhand/<rig>/sensor/<sensor>/reference   queryable: Reference (rest pins)
    inhand/<rig>/sensor/<sensor>/health      queryable: SensorHealth
    inhand/<rig>/sensor/<sensor>/preview     low-rate JPEG bytes
    inhand/<rig>/sensor/<sensor>             liveliness token of the agent
    inhand/<rig>/hub/epoch                   Epoch
    inhand/<rig>/hub/state                   HubState
    inhand/<rig>/hub/jobs                    queryable: JobRequest -> JobStatus replies
    inhand/<rig>/hub/job                     JobStatus stream (progress of the daemon's jobs)
    inhand/<rig>/hub/servos                  ServoStates stream (the daemon's last servo reading)
    inhand/<rig>/hub                         liveliness token of the hub daemon
    inhand/<rig>/sim/world                   WorldState (twin only)
    inhand/<rig>/sim/contact/<sensor>        SensorContact (twin only)
"""

from __future__ import annotations

import re

from inhand.common.errors import KeyNameError

ROOT = "inhand"
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]{0,63}$")


def check_name(name: str, what: str = "name") -> str:
    """Return ``name`` if it is usable as one key chunk, else raise :class:`KeyNameError`.

    Letters, digits, ``_ . -``; at most 64 characters; no ``*``, ``$``, ``/``, ``?``, ``#``,
    spaces or empty parts (they would be wildcards, separators or illegal in Zenoh).
    """
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):  # "$" alone allows a trailing \n
        raise KeyNameError(
            f"{what} {name!r} is not a valid name: use 1-64 letters, digits, '_', '.', '-' "
            "(no '*', '$', '/', spaces or empty names)"
        )
    return name


def _sensor_base(rig: str, sensor: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig')}/sensor/{check_name(sensor, 'sensor')}"


def sensor_token(rig: str, sensor: str) -> str:
    return _sensor_base(rig, sensor)


def pins(rig: str, sensor: str) -> str:
    return _sensor_base(rig, sensor) + "/pins"


def reference(rig: str, sensor: str) -> str:
    return _sensor_base(rig, sensor) + "/reference"


def health(rig: str, sensor: str) -> str:
    return _sensor_base(rig, sensor) + "/health"


def preview(rig: str, sensor: str) -> str:
    return _sensor_base(rig, sensor) + "/preview"


def all_pins(rig: str) -> str:
    """Wildcard over every sensor's pin stream of a rig."""
    return f"{ROOT}/{check_name(rig, 'rig')}/sensor/*/pins"


def all_health(rig: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig')}/sensor/*/health"


def all_sensor_tokens(rig: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig')}/sensor/*"


def every_rig_pins() -> str:
    """Wildcard over every sensor's pin stream of every rig (what a whole-network monitor hears)."""
    return f"{ROOT}/*/sensor/*/pins"


def every_rig_sensor_tokens() -> str:
    """Wildcard over every sensor's liveliness token of every rig."""
    return f"{ROOT}/*/sensor/*"


def hub_epoch(rig: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig')}/hub/epoch"


def hub_state(rig: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig')}/hub/state"


def hub_jobs(rig: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig')}/hub/jobs"


def hub_job_status(rig: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig')}/hub/job"


def hub_servos(rig: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig')}/hub/servos"


def hub_token(rig: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig')}/hub"


def sim_world(rig: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig')}/sim/world"


def sim_contact(rig: str, sensor: str) -> str:
    return f"{ROOT}/{check_name(rig, 'rig')}/sim/contact/{check_name(sensor, 'sensor')}"


def truth(rig: str, camera: str) -> str:
    """A truth camera's measured object pose (:class:`inhand.common.wire.TruthPose`)."""
    return f"{ROOT}/{check_name(rig, 'rig')}/truth/{check_name(camera, 'camera')}"


def sensor_of(key: str) -> str | None:
    """The sensor name in a ``.../sensor/<name>[/...]`` key, or None if it is not one."""
    parts = str(key).split("/")
    try:
        i = parts.index("sensor")
    except ValueError:
        return None
    if i + 1 >= len(parts) or parts[0] != ROOT:
        return None
    return parts[i + 1]


def is_name(name: str) -> bool:
    """Whether ``name`` passes :func:`check_name` (for names read off the network)."""
    return isinstance(name, str) and _NAME_RE.fullmatch(name) is not None


def rig_sensor_of(key: str) -> tuple[str, str] | None:
    """``(rig, sensor)`` of an ``inhand/<rig>/sensor/<sensor>[/...]`` key, read by position (a
    rig may be named ``sensor``), or None if it is not one. The chunks are returned as they
    are: check them with :func:`is_name` before trusting them."""
    parts = str(key).split("/")
    if len(parts) < 4 or parts[0] != ROOT or parts[2] != "sensor" or not parts[1] or not parts[3]:
        return None
    return parts[1], parts[3]
