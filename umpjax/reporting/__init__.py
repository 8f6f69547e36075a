"""Reporting: the grid's axes (`grid`), the paper's numbers (`paper`), intervals and paired
differences (`stats`), tables (`tables`), an evaluation's figures (`figures`) drawn as
charts (`charts`), animations (`gifs`) and training curves (`training_curves`).

Layers: docs/design.md §2."""
