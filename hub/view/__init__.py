"""The live web view of a rig (``inhand-hub view``): Zenoh -> a bounded state -> a page over HTTP."""
