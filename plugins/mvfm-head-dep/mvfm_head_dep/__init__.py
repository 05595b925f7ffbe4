"""The depth estimation modality M_dep (paper III-C.3) as an ``mvfm.heads`` plugin named ``dep``."""

__version__ = "0.1.0"
