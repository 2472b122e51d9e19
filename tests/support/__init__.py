"""What several test suites share (importable because tests/ is on the path: tests/conftest.py)."""
