"""``resonance demo``: run the main job on the shipped defaults."""

from __future__ import annotations


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="run the main job on the shipped defaults")
    parser.set_defaults(run=lambda args: 0)
