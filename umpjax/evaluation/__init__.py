"""Evaluation: what to run (`params`, `plans`), one cell (`cells`), its rows (`results`), its
files (`results_files`), the run over every cell (`evaluation`) and the memory gate (`memory`).

Layers: docs/design.md §2."""
