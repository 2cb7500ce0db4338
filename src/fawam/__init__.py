"""fawam: force-aware world action models for contact-rich manipulation."""

__version__ = "0.1.0"
