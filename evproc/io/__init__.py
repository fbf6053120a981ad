"""Streaming readers for the files event cameras write, auto-detected by content."""
