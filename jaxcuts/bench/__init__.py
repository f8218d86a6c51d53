"""Benchmarks and the paper's experiments: ``python -m jaxcuts.bench NAME`` or ``jaxcuts bench NAME``.

Each module has ``main(argv) -> int`` and prints a Markdown table (and writes JSON beside it).
"""
