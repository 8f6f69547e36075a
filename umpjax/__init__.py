"""umpjax: decentralized unlabeled motion planning with graph neural networks, in JAX."""

# pyproject.toml's version (tests/test_packaging.py checks that they agree); CHANGELOG.md
# says what each version holds.
__version__ = "0.18.0"
