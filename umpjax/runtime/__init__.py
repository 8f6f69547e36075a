"""What runs around the numbers and imports nothing else of umpjax: the device mesh
(`devices`), NaN/Inf checks (`finite`) and progress display (`progress`).

Layers: docs/design.md §2."""
