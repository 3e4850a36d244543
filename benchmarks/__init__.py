"""streamprim's benchmark suite: ``python -m benchmarks [--quick]``.

Each ``benchmarks/bench_*.py`` module exposes ``BENCHMARKS``: a mapping of name to a function
``fn(quick: bool, out: Path) -> dict``. The dict holds the raw figures, and optionally
``summary`` (one paragraph of Markdown), ``table`` (a list of row dicts) and ``figures``
(PNG paths relative to ``out``) for the report. The runner records the machine and the
method with the results, and writes ``results.json`` and ``report.md`` (with plots) to ``--out``.
"""
