"""Benchmarks run by ``resonance bench``, each side by side with its peer or published number."""
