"""Reports: text tables, results.json, matplotlib figures, report.md / report.html.

Report modules never solve: they take :class:`~locodesign.evaluate.Evaluation`
objects and format them.
"""
