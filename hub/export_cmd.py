"""``inhand-hub export --mat DATASET... --out DIR``: dataset files for other tools.

``--mat`` writes each dataset (verified on load: checksum, manifest) as a MATLAB v5 ``.mat``
file of the same name in ``DIR`` (:func:`inhand.hub.dataset.export_mat`; layout in
``docs/datasets.md``: the same array names, ``classes`` 0-based, the header as JSON text).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from inhand.common.errors import UsageError
from inhand.hub.dataset import export_mat, load_dataset

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mat", nargs="+", required=True, metavar="DATASET",
                        help="dataset files (.npz) to write as MATLAB .mat files")
    parser.add_argument("--out", required=True, help="output folder (created if needed)")


def export_all(paths: list[str], out: Path) -> list[Path]:
    """Export every dataset of ``paths`` to ``out/<stem>.mat``; returns the files written.

    All inputs are loaded (and verified) before anything is written, so a bad file among
    good ones leaves no partial export behind.
    """
    stems = [Path(p).stem for p in paths]
    dupes = sorted({s for s in stems if stems.count(s) > 1})
    if dupes:
        raise UsageError(f"several datasets would be written to the same file name: {', '.join(dupes)}.mat")
    datasets = [load_dataset(p) for p in paths]
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for stem, ds in zip(stems, datasets, strict=True):
        target = out / f"{stem}.mat"
        export_mat(ds, target)
        written.append(target)
    return written


def main(args: argparse.Namespace) -> int:
    for path in export_all(list(args.mat), Path(args.out)):
        print(path)
    return 0
