"""Reporting: results files, tables and the paper's numbers (`reporting`), figures
(`plots`) and intervals (`stats`).

Layers: docs/design.md §2."""
