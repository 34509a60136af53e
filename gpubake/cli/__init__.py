"""The command line: ``gpubake bake | demo | info | batch | serve`` (:mod:`.main`)."""

from __future__ import annotations

from .main import build_parser, main

__all__ = ["build_parser", "main"]
