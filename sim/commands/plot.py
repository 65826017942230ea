"""``resonance plot [MODEL] --dataset DIR -o OUTDIR``: figures as PNG files.

Without MODEL it draws the dataset figures (demonstrations in the proximity-height plane as in
the paper's Fig. 3(a), speed profiles, top view). With MODEL, a trained handover model bundle,
it also draws the model figures over the same dataset: the DS GMMs and GMR means (Fig. 3 b-d),
the coupling GMM (Fig. 4; left out, with a note, when the dataset has no handover with a
recorded follower) and the evidence over time of one handover and one placement (see
:mod:`sim.plots.model`).
"""

from __future__ import annotations

import sys
from pathlib import Path

from sim.commands.outputs import DIR


def register(subparsers) -> None:
    parser = subparsers.add_parser("plot", help="draw figures as PNG files")
    parser.add_argument("model", type=Path, nargs="?", metavar="MODEL",
                        help="a trained model bundle: also draw the model figures")
    parser.add_argument("--dataset", type=Path, required=True, metavar="DIR",
                        help="a dataset in the trial layout")
    parser.add_argument("-o", "--out", type=Path, required=True, metavar="OUTDIR",
                        help="folder for the PNG files")
    parser.set_defaults(run=run, outputs={"out": DIR})


def run(args) -> int:
    from sim.data.recordings import read_dataset
    from sim.plots.dataset import plot_dataset

    # Load the model first: a bad model file fails before any figure is written.
    model = None
    if args.model is not None:
        from intent.bundle import load_handover_model

        model = load_handover_model(args.model)
    dataset = read_dataset(args.dataset)
    written = plot_dataset(dataset, args.out)
    if model is not None:
        from sim.plots.model import plot_model

        model_figures = plot_model(model, dataset, args.out)
        stale = args.out / "coupling.png"
        if stale not in model_figures:
            # An earlier run's figure would pass for this dataset's.
            removed = stale.is_file()
            if removed:
                stale.unlink()
            print("resonance plot: coupling.png left out: the dataset has no handover trial "
                  "with follower data to draw the coupling over"
                  + (" (the earlier coupling.png removed)" if removed else ""), file=sys.stderr)
        written += model_figures
    for path in written:
        print(path)
    return 0
