"""mvfm: the Multimodal Vision Fusion Model platform for visual indoor navigation research."""

__version__ = "0.1.0"
