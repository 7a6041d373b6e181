"""Stage 5, learning from measurements: ``identify`` (the paper's section 3 bench methods),
``fit`` (full-model least squares), ``compare`` (model vs measurement), ``diagnose``
(which physical effect is missing) and ``synthetic`` (quick self-made test records)."""
