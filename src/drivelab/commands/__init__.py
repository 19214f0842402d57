"""drivelab's verbs, one module each: what ``python -m drivelab.<verb>`` runs (collect, train,
evaluate, pipeline, report, openloop, raters, plugins, rl) and the multi-stage runner the
pipeline uses (:mod:`.stages`). The top layer: nothing below imports it.
"""
