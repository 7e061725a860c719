"""Hypothesis profiles for the core's property tests.

``ci`` (the default) is reproducible: examples are derived from each test's name
(``derandomize``) and no example database is read or written, so a run never depends on
an earlier one and leaves no ``.hypothesis/`` directory. ``dev`` is hypothesis' own
default (random examples, the local database), for hunting new counterexamples:
``HYPOTHESIS_PROFILE=dev pytest test/core``. A test's own ``@settings`` (example counts,
``deadline=None``) apply on top of either profile.
"""
import os

from hypothesis import settings

settings.register_profile('ci', derandomize=True, database=None, deadline=None,
                          print_blob=True)
settings.register_profile('dev', deadline=None)
settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'ci'))
