"""Test-only code shared by the tests and the bench scripts (not part of the package).

Import as ``tests.helpers.<module>``: tests/conftest.py and the bench scripts put the
repository root on sys.path (``tests`` is a namespace package: tests/ has no
``__init__.py``).
"""
