"""The semantic segmentation modality M_seg (paper III-C.2) as an ``mvfm.heads`` plugin named ``seg``."""

__version__ = "0.1.0"
