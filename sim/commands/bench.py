"""``resonance bench``: performance and accuracy benchmarks side by side with peers."""

from __future__ import annotations


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="benchmarks side by side with peers")
    parser.add_subparsers(dest="target", metavar="TARGET", required=True)
