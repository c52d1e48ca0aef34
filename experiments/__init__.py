"""The papers' experiments on the twin, one command each: ``inhand-hub experiment NAME``.

One module per experiment (``plan(quick, runs)`` and ``run(experiment, plan)``), the shared
twin session (:mod:`.rig`), scoring and writing (:mod:`.runner`), figures (:mod:`.figures`)
and the papers' published figures (:mod:`.paper_values`). The table below is explicit: only the
module of the experiment being run is imported.
"""

from __future__ import annotations

#: name -> (module, one-line help)
EXPERIMENTS: dict[str, tuple[str, str]] = {
    "seed000-tracking": ("inhand.experiments.seed000_tracking",
                         "seed 000 Figs. 9-11: offline vs online tracking, M2, 20/25/30 mm cylinders"),
    "seed001-training-sets": ("inhand.experiments.seed001_training_sets",
                              "seed 001 Fig. 9-10, Table II: 1/5/10 training sets and four cylinders, GR2"),
    "seed001-placement": ("inhand.experiments.seed001_placement",
                          "seed 001 Table III: placement offset -3..+3 mm, and training over placements"),
    "identify": ("inhand.experiments.identification",
                 "beyond the papers: which cylinder and where, while manipulating (M2, 20/25/30 mm)"),
}
