"""The pieces of the study report (:mod:`drivelab.commands.report`), one job each:
:mod:`.jobs` (finding and reading the jobs' results), :mod:`.paired` (paired differences and
their verdicts), :mod:`.tables` (the table kinds), :mod:`.markdown` (the Markdown view),
:mod:`.records` (the per-table job records and tables rebuilt from them)."""
