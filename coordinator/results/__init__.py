"""``bfc-results``: what was run, as tables, JSON, comparisons and curves.

Every command opens the database read-only (store/reads/) and formats what the reader
returns: ``cli`` (the commands), ``table`` (Table 1 layout), ``compare`` (paired by seed),
``curves`` (learning-curve figures).
"""
