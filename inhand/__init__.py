"""inhand: model-free tactile in-hand manipulation.

The distribution installs one package, ``inhand``, whose parts live in the repository's
top-level folders (the mapping is in pyproject.toml):

- ``inhand.common``: the wire (messages over Zenoh), configs, sessions, errors, logs;
- ``inhand.edge``: the edge agent that runs on each sensor's Raspberry Pi (capture, detect,
  track, publish pins);
- ``inhand.hub``: the desktop side (fusion of the sensors, perception, the gripper driver,
  manipulation, datasets, the daemon and its command line);
- ``inhand.twin``: the digital twin (simulated world and hands, emulated servo bus, renderer,
  synthetic camera), which nothing of ``edge`` or ``hub`` imports;
- ``inhand.experiments``: the seed papers' experiments and the end-to-end demo on the twin.
"""

__version__ = "0.1.0"
