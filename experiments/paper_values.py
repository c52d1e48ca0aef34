"""The seed papers' published figures, in one table, with where each comes from.

Seed 000: Ward-Cherrier et al., "Tactile manipulation with a TacThumb integrated on the
Open-Hand M2 gripper" (IEEE RA-L 2016). Seed 001: Ward-Cherrier et al., "Model-free precise
in-hand manipulation with a 3d-printed tactile gripper" (IEEE RA-L 2017, vol. 2 no. 4).
Keys are the ``results.json`` run fields they compare with; ``*_spread`` is the paper's "±"
(the standard deviation between its five runs). Errors in mm (seed 000) or degrees (seed 001).
"""

from __future__ import annotations

from typing import Any

SEED000 = "seed 000 (TacThumb on the M2)"
SEED001 = "seed 001 (two TacTips on the GR2)"

#: Seed 000, per cylinder diameter (mm). Passive: Sec. IV-B / Fig. 8 (25 mm only: ~0.1 mm over
#: 5-20 mm, worst 0.6 mm near the tip). Offline tracking: Sec. IV-C / Fig. 9, "apparently
#: perfect (0 mm deviation)". Online: Sec. IV-C / Fig. 10, "errors typically below 1 mm";
#: Sec. IV-D / Fig. 11, "an accuracy of ~1 mm across the 20 mm range for all 3 cylinders".
M2_TRACKING: dict[float, dict[str, Any]] = {
    20.0: {"active_mean_error": 1.0, "source": f"{SEED000}, Sec. IV-D, Fig. 11 (~1 mm)"},
    25.0: {"passive_5_20mm": 0.1, "passive_worst_0_5mm": 0.6, "offline_mean_error": 0.0,
           "active_mean_error": 1.0,
           "source": f"{SEED000}, Sec. IV-B Fig. 8; Sec. IV-C Figs. 9-10 (offline 0 mm, online < 1 mm)"},
    30.0: {"active_mean_error": 1.0, "source": f"{SEED000}, Sec. IV-D, Fig. 11 (~1 mm)"},
}

#: Seed 001, 20 mm cylinder, by number of training sets: passive e over all locations
#: (Sec. IV-B, Fig. 7) and active trajectory error (Sec. IV-C, Fig. 9).
GR2_TRAINING_SETS: dict[int, dict[str, Any]] = {
    1: {"passive_mean_error": 2.1, "active_mean_error": 5.0,
        "source": f"{SEED001}, Sec. IV-B (Fig. 7) and IV-C (Fig. 9)"},
    5: {"passive_mean_error": 0.7, "active_mean_error": 3.8,
        "source": f"{SEED001}, Sec. IV-B (Fig. 7) and IV-C (Fig. 9)"},
    10: {"passive_mean_error": 0.2, "active_mean_error": 3.4,
         "source": f"{SEED001}, Sec. IV-B (Fig. 7) and IV-C (Fig. 9)"},
}

#: Seed 001, Table II (ten training sets, five runs each) and Table I's passive e per cylinder.
GR2_TABLE_II: dict[float, dict[str, Any]] = {
    20.0: {"active_mean_error": 3.9, "active_mean_error_spread": 0.2,
           "active_first30_error": 4.4, "active_first30_error_spread": 0.4,
           "active_last30_error": 2.9, "active_last30_error_spread": 0.5, "passive_mean_error": 0.4},
    25.0: {"active_mean_error": 4.8, "active_mean_error_spread": 0.2,
           "active_first30_error": 3.9, "active_first30_error_spread": 0.5,
           "active_last30_error": 3.9, "active_last30_error_spread": 0.5, "passive_mean_error": 0.1},
    30.0: {"active_mean_error": 4.2, "active_mean_error_spread": 0.2,
           "active_first30_error": 4.8, "active_first30_error_spread": 0.5,
           "active_last30_error": 1.3, "active_last30_error_spread": 0.4, "passive_mean_error": 0.1},
    35.0: {"active_mean_error": 4.3, "active_mean_error_spread": 0.2,
           "active_first30_error": 7.5, "active_first30_error_spread": 0.6,
           "active_last30_error": 1.1, "active_last30_error_spread": 0.8, "passive_mean_error": 0.0},
}
TABLE_II_SOURCE = f"{SEED001}, Table II (active) and Table I (passive e, ten training sets)"

#: Seed 001, Table III: 20 mm cylinder, trained at placement 0, five runs per placement (mm
#: along the axis from the palm; negative = towards the palm).
GR2_TABLE_III: dict[float, dict[str, Any]] = {
    -3.0: {"active_mean_error": 20.2, "active_mean_error_spread": 0.5},
    -1.5: {"active_mean_error": 13.4, "active_mean_error_spread": 0.4},
    0.0: {"active_mean_error": 5.7, "active_mean_error_spread": 0.2},
    1.5: {"active_mean_error": 7.9, "active_mean_error_spread": 0.3},
    3.0: {"active_mean_error": 16.7, "active_mean_error_spread": 0.5},
}
TABLE_III_SOURCE = f"{SEED001}, Table III"


def with_source(values: dict[str, Any] | None, source: str) -> dict[str, Any]:
    """``values`` plus ``source`` (a copy); an empty dict when the paper has no such figure."""
    if not values:
        return {}
    out = dict(values)
    out.setdefault("source", source)
    return out
