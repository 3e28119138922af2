"""stiacciato: single-point-perspective paintings to tactile bas-reliefs (Furferi et al. 2014)."""

__version__ = "0.1.0"
