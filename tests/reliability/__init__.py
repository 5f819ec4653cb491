"""Helpers of the reliability suite (issue 8): a corpus of malformed inputs built in a temporary
folder, and the fault scenarios that ``tests/test_reliability.py`` asserts on and
``workflows/reliability_report.py`` tabulates."""
