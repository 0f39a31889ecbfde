"""Results: what a run's numbers are and how they are kept.

``metrics.py`` figures of one run (MPG, NEC, efficiencies, timing), ``paper.py`` the paper's
published figures and our comparison with them, ``atomic.py`` writes that a crash cannot
leave half-done. Judgements on a run's figures (timing verdicts, JUnit files) belong here too.
Imports only ``plant`` / ``controller`` / ``dbc`` and ``hil_runner.errors``.
"""
