"""``resonance dataset``: generate the synthetic dataset, import recordings, describe a dataset.

    resonance dataset synth OUT [--seed N] [--dyads N] [--trials-per-label N] [--folds N]
                            [--overwrite]
    resonance dataset import motive SRC... -o OUT --leader NAME [--follower NAME]
                                    --label handover|place [--subject NAME] [--no-align]
                                    [--up y|z] [--append | --overwrite]
    resonance dataset import kth SRC -o OUT [--subject NAME] [--whole] [--overwrite]
    resonance dataset stats DIR [--json FILE]

A folder that already holds a dataset (a ``manifest.csv``) is written into only with
``--overwrite`` (or, for Motive, ``--append``): the new dataset replaces the old one's
manifest, ``dataset.json`` and trial files (the old trial files the new manifest does not list
are removed); other files, such as ``folds.csv`` (unless ``synth --folds`` writes one) or a
README, are left as they are.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from sim.commands.arguments import count, seed
from sim.commands.outputs import DIR, FILE

DEFAULT_SEED = 7
DEFAULT_DYADS = 8


def register(subparsers) -> None:
    parser = subparsers.add_parser("dataset", help="generate, import or describe a dataset")
    jobs = parser.add_subparsers(dest="job", metavar="JOB", required=True)

    synth = jobs.add_parser("synth", help="generate the synthetic human-human dataset")
    synth.add_argument("out", type=Path, metavar="OUT", help="output folder")
    synth.add_argument("--seed", type=seed, default=DEFAULT_SEED,
                       help=f"random seed (default {DEFAULT_SEED}, the shipped datasets/hhi)")
    synth.add_argument("--dyads", type=count, default=DEFAULT_DYADS,
                       help=f"number of dyads (default {DEFAULT_DYADS})")
    synth.add_argument("--trials-per-label", type=count, default=6,
                       help="handover trials and place trials per dyad (default 6)")
    synth.add_argument("--folds", type=count, default=None, metavar="N",
                       help="also write folds.csv: N folds of consecutive dyads, for "
                            "resonance cv (default: none)")
    add_overwrite_argument(synth)
    synth.set_defaults(run=run_synth, outputs={"out": DIR})

    importer = jobs.add_parser("import", help="convert recordings into the trial layout")
    formats = importer.add_subparsers(dest="format", metavar="FORMAT", required=True)
    motive = formats.add_parser("motive", help="OptiTrack Motive CSV exports (one trial each)")
    motive.add_argument("sources", type=Path, nargs="+", metavar="SRC",
                        help="Motive CSV files, or folders of them (searched recursively)")
    motive.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    motive.add_argument("--leader", required=True, help="rigid body or marker of the leader")
    motive.add_argument("--follower", help="rigid body or marker of the follower (optional)")
    motive.add_argument("--label", required=True, choices=("handover", "place"),
                        help="the action in every imported file")
    motive.add_argument("--subject", help="subject name (default: the folder each file lies in "
                                          "under SRC, or SRC's name for a file directly in "
                                          "it, or a file's own folder's name)")
    motive.add_argument("--no-align", action="store_true",
                        help="keep the export's horizontal axes (only turn its up axis into "
                             "z; with --append the dataset's frame is used)")
    motive.add_argument("--up", choices=("y", "z"), default="y",
                        help="the export's up axis (default y, Motive's default)")
    existing = motive.add_mutually_exclusive_group()
    existing.add_argument("--append", action="store_true",
                          help="add to the dataset already in OUT, with its frame (give "
                               "the --up it was imported with)")
    add_overwrite_argument(existing)
    motive.set_defaults(run=run_import_motive, outputs={"out": DIR})
    kth = formats.add_parser("kth", help="KTH handovers dataset (Khanna et al.)")
    kth.add_argument("source", type=Path, metavar="SRC",
                     help="one handover folder, or a folder of handover folders")
    kth.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    kth.add_argument("--subject", help="subject name of every trial (default: each "
                                       "handover's pair, the PairN folder it lies in, else "
                                       "'kth')")
    kth.add_argument("--whole", action="store_true",
                     help="keep each whole recording (default: each trial ends at its "
                          "exchange, the hands' closest approach, before the giver's "
                          "retraction)")
    add_overwrite_argument(kth)
    kth.set_defaults(run=run_import_kth, outputs={"out": DIR})

    stats = jobs.add_parser("stats", help="describe a dataset in the trial layout")
    stats.add_argument("dataset", type=Path, metavar="DIR", help="a dataset folder")
    stats.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")
    stats.set_defaults(run=run_stats, outputs={"json": FILE})


def add_overwrite_argument(parser) -> None:
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the dataset the output folder already holds")


def _replaceable(out: Path, overwrite: bool, append: bool | None = None) -> set[Path]:
    """The trial files of the dataset ``out`` already holds, checked before any work: a
    folder holding a dataset is refused unless ``overwrite`` (or ``append``, where the
    command offers it: not None)."""
    from dynamics.errors import DataError
    from sim.data.recordings import read_csv_rows

    manifest = out / "manifest.csv"
    if append or not manifest.is_file():
        return set()
    if not overwrite:
        raise DataError("the output folder already holds a dataset; --overwrite replaces it"
                        + ("" if append is None else " (--append adds to it)"), manifest)
    return _listed_files(out, read_csv_rows(manifest))


def _listed_files(out: Path, rows) -> set[Path]:
    """The trial files a manifest's ``rows`` list, resolved, those inside ``out`` only."""
    header = [name.strip() for name in rows[0]] if rows else []
    if "file" not in header:
        return set()
    column, inside = header.index("file"), out.resolve()
    listed = {(out / row[column].strip()).resolve() for row in rows[1:] if len(row) > column}
    return {path for path in listed if path.is_relative_to(inside)}


def _remove_stale(out: Path, old: set[Path]) -> None:
    """Remove the old dataset's trial files the new manifest does not list."""
    from sim.data.recordings import read_csv_rows

    stale = sorted(path for path in old - _listed_files(out, read_csv_rows(out / "manifest.csv"))
                   if path.is_file())
    for path in stale:
        path.unlink()
    if stale:
        print(f"removed {len(stale)} trial files of the dataset replaced", file=sys.stderr)


def run_synth(args) -> int:
    from sim.commands.progress import Progress
    from sim.data.synthetic import write_synthetic_dataset

    old = _replaceable(args.out, args.overwrite)
    progress = Progress(args.dyads, "dyad")
    out = write_synthetic_dataset(args.out, args.seed, args.dyads, args.trials_per_label,
                                  on_dyad=progress.step, folds=args.folds)
    _remove_stale(out, old)
    if args.folds is None:
        _check_kept_folds(out, args.dyads)
    print(out)
    return 0


def _check_kept_folds(out: Path, n_dyads: int) -> None:
    """Warn when a ``folds.csv`` left as it was no longer fits the new dyads (``resonance cv``
    would refuse it)."""
    from dynamics.errors import DataError
    from sim.data.folds import read_dataset_folds
    from sim.data.synthetic.generate import dyad_names

    try:
        read_dataset_folds(out, dyad_names(n_dyads))
    except DataError as error:
        print(f"resonance dataset synth: warning: the kept folds.csv no longer fits the new "
              f"dyads ({error}); --folds N writes a new one", file=sys.stderr)


def run_import_motive(args) -> int:
    from dynamics.errors import DataError
    from sim.commands.progress import Progress
    from sim.data.importers.motive import default_name, import_motive

    files, names = [], []
    for source in args.sources:
        found = _motive_files(source, args.out) if source.is_dir() else {
            source: default_name(source)}
        if not found:
            raise DataError("no Motive CSV file (*.csv, any case, searched recursively) in "
                            "this folder", source)
        if source.is_dir() and args.subject is None:
            _say_subjects(found, source)
        files += found
        names += found.values()
    old = _replaceable(args.out, args.overwrite, args.append)
    progress = Progress(len(files), "file")
    out = import_motive(files, args.out, leader=args.leader, follower=args.follower,
                        label=args.label, subject=args.subject, align=not args.no_align,
                        up_axis=args.up, append=args.append, on_file=progress.step,
                        names=names)
    _remove_stale(out, old)
    print(out)
    return 0


def _motive_files(folder: Path, out: Path) -> dict[Path, str]:
    """The CSV files at or under ``folder`` (``.csv`` in any case; linked folders followed,
    each real folder once; hidden files and folders, ``.ipynb_checkpoints``, macOS's ``._``
    files, left out; none inside ``out``), sorted, each with its qualified name for
    :func:`sim.data.importers.motive.import_motive`: the folder's own name for a file
    directly in it (``P01/take1.csv``), else its path under it (``P01/day2/take1.csv`` under
    the folder given: its first folder is the subject)."""
    inside, seen, found = out.resolve(), set(), []
    for root, folders, files in os.walk(folder, followlinks=True):
        real = os.stat(root)
        if (real.st_dev, real.st_ino) in seen or Path(root).resolve().is_relative_to(inside):
            folders[:] = []
            continue
        seen.add((real.st_dev, real.st_ino))
        folders[:] = sorted(name for name in folders if not name.startswith("."))
        found += [Path(root) / name for name in files
                  if name.lower().endswith(".csv") and not name.startswith(".")]
    return {path: (f"{folder.resolve().name}/{path.name}" if path.parent == folder
                   else path.relative_to(folder).as_posix()) for path in sorted(found)}


def _say_subjects(found: dict[Path, str], folder: Path) -> None:
    """One line on stderr naming the subjects that the folders under ``folder`` gave its
    takes, when there are such folders: ``P01/day1/...`` and ``P01/day2/...`` given as
    ``P01`` are subjects ``day1`` and ``day2`` (``--subject`` names one person's)."""
    from collections import Counter

    subjects = Counter(name.split("/")[0] for path, name in found.items()
                       if path.parent != folder)
    if subjects:
        listed = ", ".join(f"{subject} ({n} take{'s' if n > 1 else ''})"
                           for subject, n in sorted(subjects.items()))
        print(f"resonance dataset import motive: subjects from the folders under {folder}: "
              f"{listed} (give --subject if they are one person's)", file=sys.stderr)


def run_import_kth(args) -> int:
    from sim.commands.progress import Progress
    from sim.data.importers.kth import find_handovers, import_kth

    old = _replaceable(args.out, args.overwrite)
    folders = find_handovers(args.source)
    progress = Progress(len(folders), "handover")
    out = import_kth(args.source, args.out, subject=args.subject, on_handover=progress.step,
                     whole=args.whole)
    _remove_stale(out, old)
    print(out)
    return 0


def run_stats(args) -> int:
    from sim.data.recordings import read_dataset
    from sim.data.stats import (
        dataset_statistics,
        leave_one_subject_out_has_both_labels,
        nearest_class_mean_accuracy,
    )

    dataset = read_dataset(args.dataset)
    stats = dataset_statistics(dataset)
    if leave_one_subject_out_has_both_labels(dataset):
        stats["nearest_class_mean_accuracy"] = {
            f"{int(fraction * 100)}%": nearest_class_mean_accuracy(dataset, fraction)
            for fraction in (0.2, 0.5, 1.0)}
    text = json.dumps(stats, indent=2, sort_keys=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n", encoding="utf-8")
    sys.stdout.write(text + "\n")
    return 0
