"""The test suite, one folder per package under test; shared helpers in ``tests.support``,
shared fixtures in ``tests/conftest.py``. A package, so that test modules of the same name in
different folders import under names of their own (``tests.runtime.test_faults``)."""
