"""The recordings' message definitions (ros2msg text, each with the definitions it uses).

MCAP carries each channel's schema text, so a reader needs no ROS install and no message
package: Foxglove, Lichtblick, the ``mcap`` CLI and ``mcap-ros2-support`` decode the custom
``inhand_msgs`` types from the file itself. Standard messages are used wherever one fits
(``sensor_msgs/msg/JointState``, ``sensor_msgs/msg/CompressedImage``); no standard message holds
a tactile sensor's pins with their seen flags and the move they belong to, nor a Bayesian
filter's step, hence the three custom ones. Their text is part of the recording format:
change a field only with :data:`FORMAT` (readers check it).
"""

from __future__ import annotations

#: the recording format: metadata ``inhand.recording`` key ``format``
FORMAT = "inhand.recording/1"

_SEP = "=" * 80

TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"

JOINT_STATE = """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
"""

COMPRESSED_IMAGE = """std_msgs/Header header
string format
uint8[] data
"""

PIN_FRAME = """# One frame of one tactile sensor's tracked pins, in the tracker's fixed pin order.
# header.stamp: when the camera took the frame (the edge's capture time); frame_id: the sensor.
std_msgs/Header header
string sensor
uint64 seq             # the edge agent's frame number
uint64 epoch           # the settled move the frame was taken after (the hub's epoch)
int32 move             # the manipulation move it was gathered for, -1 outside a manipulation
bool deflection        # true: x, y are deflections from the rest pins (an offline run's test-set frame)
float64[] x            # px in the sensor's camera image
float64[] y
bool[] seen            # whether the tracker saw each pin in this frame (empty: not known)
"""

REFERENCE = """# A sensor's reference (rest) pins: what the hub subtracts from each frame (deflections).
std_msgs/Header header
string sensor
float64[] x
float64[] y
"""

MOVE = """# One decision of a manipulation, written after the move it commanded.
# header.stamp: when the decision was taken.
std_msgs/Header header
uint32 move            # 0-based
uint64 epoch           # the epoch of the pin frames this decision used (offline: the move)
string units           # of target, estimate, true_location: "mm" or "deg"
float64 target
float64 estimate       # the belief's estimate before the move
float64 estimate_std   # the posterior's standard deviation
int32 position         # the commanded class before the move
int32 command          # classes moved
int8 direction         # direction of travel the frames were scored in: +1, -1, 0 unknown
float64 true_location  # where the object was after the move (NaN: unknown)
float64[] posterior    # over the location classes (class values: the run's metadata)
"""


def _with(text: str, *deps: tuple[str, str]) -> str:
    return text + "".join(f"{_SEP}\nMSG: {name}\n{body}" for name, body in deps)


_HEADER_DEPS = (("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME))

#: type name -> its ros2msg text with every definition it uses
SCHEMAS: dict[str, str] = {
    "sensor_msgs/msg/JointState": _with(JOINT_STATE, *_HEADER_DEPS),
    "sensor_msgs/msg/CompressedImage": _with(COMPRESSED_IMAGE, *_HEADER_DEPS),
    "inhand_msgs/msg/PinFrame": _with(PIN_FRAME, *_HEADER_DEPS),
    "inhand_msgs/msg/Reference": _with(REFERENCE, *_HEADER_DEPS),
    "inhand_msgs/msg/Move": _with(MOVE, *_HEADER_DEPS),
}

JOINTS_TOPIC = "/joint_states"
MOVE_TOPIC = "/manipulation/move"


def pins_topic(sensor: str) -> str:
    return f"/{sensor}/pins"


def reference_topic(sensor: str) -> str:
    return f"/{sensor}/reference"


def preview_topic(sensor: str) -> str:
    return f"/{sensor}/preview"


def header(stamp_ns: int, frame_id: str) -> dict[str, object]:
    return {"stamp": {"sec": int(stamp_ns // 1_000_000_000), "nanosec": int(stamp_ns % 1_000_000_000)},
            "frame_id": frame_id}
