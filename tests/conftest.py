"""Shared fixtures. Rendering tests need a non-interactive matplotlib backend."""
import os

os.environ.setdefault("MPLBACKEND", "Agg")
