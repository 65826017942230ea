"""``resonance plot [MODEL] --dataset DIR -o OUTDIR``: figures as PNG files.

Without MODEL it draws the dataset figures (demonstrations in the proximity-height plane as in
the paper's Fig. 3(a), and speed profiles). Figures of a trained model are not available yet.
"""

from __future__ import annotations

from pathlib import Path

from dynamics.errors import MotorResonanceError


class ModelFiguresUnavailable(MotorResonanceError):
    """``resonance plot MODEL``: model figures are not implemented yet."""


def register(subparsers) -> None:
    parser = subparsers.add_parser("plot", help="draw figures as PNG files")
    parser.add_argument("model", type=Path, nargs="?", metavar="MODEL",
                        help="a trained model bundle (model figures: not available yet)")
    parser.add_argument("--dataset", type=Path, required=True, metavar="DIR",
                        help="a dataset in the trial layout")
    parser.add_argument("-o", "--out", type=Path, required=True, metavar="OUTDIR",
                        help="folder for the PNG files")
    parser.set_defaults(run=run)


def run(args) -> int:
    if args.model is not None:
        raise ModelFiguresUnavailable(
            f"{args.model}: model figures are not available yet; run without MODEL to draw "
            "the dataset figures")
    from sim.plot_dataset import plot_dataset
    from sim.recordings import read_dataset

    for path in plot_dataset(read_dataset(args.dataset), args.out):
        print(path)
    return 0
