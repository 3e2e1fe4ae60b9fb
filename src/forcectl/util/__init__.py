"""Plumbing every room uses: atomic files, YAML reading, output folders, interrupt handling, JSON values."""
