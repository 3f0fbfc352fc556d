"""indoordepth: self-supervised monocular indoor depth (IndoorDepth, Fan et al.) from raw NYU Depth V2."""

__version__ = "0.1.0"
