"""Test-suite configuration.

Hypothesis profiles: under CI (``CI`` set in the environment, as ``.ci/run`` runs) the
examples are derandomised, so a landing is judged on the same examples every time and a
rare counterexample cannot make CI flaky; on a developer's machine they are random, so
repeated local runs keep exploring (a counterexample found there is saved in
``.hypothesis/`` and replayed until fixed).
"""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True)
settings.register_profile("dev", deadline=None, print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") else "dev")
