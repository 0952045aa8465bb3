"""Test and benchmark support code (not part of the extension)."""
