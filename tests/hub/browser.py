"""Debian's headless chromium for playwright: where it is and the launch flags that work here
(playwright must never download a browser of its own; .ci/run installs this one)."""

from __future__ import annotations

CHROMIUM = "/usr/bin/chromium"
LAUNCH_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync"]
