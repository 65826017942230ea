"""``resonance dataset``: generate the synthetic dataset, import recordings, describe a dataset.

    resonance dataset synth OUT [--seed N] [--dyads N] [--trials-per-label N]
    resonance dataset import motive SRC... -o OUT --leader NAME [--follower NAME]
                                    --label handover|place [--subject NAME] [--no-align]
                                    [--up y|z] [--append]
    resonance dataset import kth SRC -o OUT [--subject NAME]
    resonance dataset stats DIR [--json FILE]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sim.commands.arguments import seed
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
    synth.add_argument("--dyads", type=positive_count, default=DEFAULT_DYADS,
                       help=f"number of dyads (default {DEFAULT_DYADS})")
    synth.add_argument("--trials-per-label", type=positive_count, default=6,
                       help="handover trials and place trials per dyad (default 6)")
    synth.set_defaults(run=run_synth, outputs={"out": DIR})

    importer = jobs.add_parser("import", help="convert recordings into the trial layout")
    formats = importer.add_subparsers(dest="format", metavar="FORMAT", required=True)
    motive = formats.add_parser("motive", help="OptiTrack Motive CSV exports (one trial each)")
    motive.add_argument("sources", type=Path, nargs="+", metavar="SRC",
                        help="Motive CSV files, or folders of them")
    motive.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    motive.add_argument("--leader", required=True, help="rigid body or marker of the leader")
    motive.add_argument("--follower", help="rigid body or marker of the follower (optional)")
    motive.add_argument("--label", required=True, choices=("handover", "place"),
                        help="the action in every imported file")
    motive.add_argument("--subject", help="subject name (default: each file's folder name)")
    motive.add_argument("--no-align", action="store_true",
                        help="keep Motive's horizontal axes (only convert Y up to z up)")
    motive.add_argument("--up", choices=("y", "z"), default="y",
                        help="the export's up axis (default y, Motive's default)")
    motive.add_argument("--append", action="store_true",
                        help="add to the dataset already in OUT, with its frame")
    motive.set_defaults(run=run_import_motive, outputs={"out": DIR})
    kth = formats.add_parser("kth", help="KTH handovers dataset (Khanna et al.)")
    kth.add_argument("source", type=Path, metavar="SRC",
                     help="one handover folder, or a folder of handover folders")
    kth.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    kth.add_argument("--subject", default="kth", help="subject name (default 'kth')")
    kth.set_defaults(run=run_import_kth, outputs={"out": DIR})

    stats = jobs.add_parser("stats", help="describe a dataset in the trial layout")
    stats.add_argument("dataset", type=Path, metavar="DIR")
    stats.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")
    stats.set_defaults(run=run_stats, outputs={"json": FILE})


def positive_count(text: str) -> int:
    value = int(text)
    if value < 1:
        raise ValueError(text)
    return value


def run_synth(args) -> int:
    from sim.commands.progress import Progress
    from sim.data.synthetic import write_synthetic_dataset

    progress = Progress(args.dyads, "dyad")
    out = write_synthetic_dataset(args.out, args.seed, args.dyads, args.trials_per_label,
                                  on_dyad=progress.step)
    print(out)
    return 0


def run_import_motive(args) -> int:
    from sim.commands.progress import Progress
    from sim.data.importers.motive import import_motive

    files = []
    for source in args.sources:
        files += sorted(source.glob("*.csv")) if source.is_dir() else [source]
    progress = Progress(len(files), "file")
    out = import_motive(files, args.out, leader=args.leader, follower=args.follower,
                        label=args.label, subject=args.subject, align=not args.no_align,
                        up_axis=args.up, append=args.append, on_file=progress.step)
    print(out)
    return 0


def run_import_kth(args) -> int:
    from sim.commands.progress import Progress
    from sim.data.importers.kth import find_handovers, import_kth

    folders = find_handovers(args.source)
    progress = Progress(len(folders), "handover")
    out = import_kth(args.source, args.out, subject=args.subject, on_handover=progress.step)
    print(out)
    return 0


def run_stats(args) -> int:
    from sim.data.recordings import read_dataset
    from sim.data.stats import dataset_statistics, nearest_class_mean_accuracy

    dataset = read_dataset(args.dataset)
    stats = dataset_statistics(dataset)
    if len(dataset.subjects) > 1 and all(stats["labels"].get(label) for label in
                                         ("handover", "place")):
        stats["nearest_class_mean_accuracy"] = {
            f"{int(fraction * 100)}%": nearest_class_mean_accuracy(dataset, fraction)
            for fraction in (0.2, 0.5, 1.0)}
    text = json.dumps(stats, indent=2, sort_keys=True)
    if args.json is not None:
        args.json.write_text(text + "\n", encoding="utf-8")
    sys.stdout.write(text + "\n")
    return 0
