"""docs/results.md: the paper's learning experiments (Tables II/III, Fig 4, 6, 7, 8, 9) on the datasets
of one or more robot profiles, side by side, with the noise floor, the friction band and a discussion
(``python -m lab.trainer report``; docs/learning.md).

Modules, by job: ``config`` (ReportConfig, the presets), ``datasets`` (reading a profile's datasets),
``paper`` (the paper's numbers), ``compute`` (one profile's experiments: a ProfileRun), ``figures``,
``tables`` (the markdown tables), ``discussion`` (the discussion text), ``markdown`` (the document),
``payload`` (bench_payload's JSON as a section), ``splice`` (that section between its markers, also
into a written report), ``generate`` (the whole report), ``synthetic`` (SYNTHETIC stand-in presets).
"""
