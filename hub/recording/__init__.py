"""MCAP recordings of runs in ROS 2 encoding, and their replay (docs/recording.md)."""
