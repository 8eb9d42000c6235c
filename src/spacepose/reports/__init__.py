"""What the commands write: files (JSON, CSV, predictions), markdown tables, figures and overlays,
and the evaluation and tracking reports.

Modules: ``files`` (atomic JSON / CSV writers, the SPARK submission and keypoints CSVs of
``Predictions``), ``tables`` (markdown), ``figures`` (plots, overlays, PNGs), ``evaluation``
(``spacepose evaluate``'s report.md), ``tracking`` (``spacepose track``'s outputs), ``comparison``
(``spacepose compare``'s table of several evaluations). Reports sit above inference (they read
``Predictions``) and below the pipeline that calls them.
"""
