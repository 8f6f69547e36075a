"""umpjax: decentralized unlabeled motion planning with graph neural networks, in JAX."""
