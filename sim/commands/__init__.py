"""Sub-commands of ``resonance``; each module exposes ``register(subparsers)``."""
