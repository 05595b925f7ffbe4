"""The ``cells`` head: the ground-truth backbone's per-cell feature map predicted from RGB (see README.md)."""

__version__ = "0.1.0"
