"""The object detection modality M_det (paper III-C.4) as an ``mvfm.heads`` plugin named ``det``."""

__version__ = "0.1.0"
