"""Report: report.md / report.html and figures of a run folder, from its saved files only.

``write.py`` the page (``write_report``, ``report_main``), ``data.py`` reading a run folder,
``tables.py`` the tables, ``plots.py`` the figures, ``html.py`` Markdown to one HTML file.
Imports ``results`` and below; it never runs anything.
"""

from .write import build_markdown, main, report_main, write_report

__all__ = ["build_markdown", "main", "report_main", "write_report"]
