"""hil_runner: the bench's runner, the only package that sees both plant and controller.

One folder per job, imports top to bottom (docs/architecture.md, tests/test_boundaries.py):
``cli`` -> ``commands`` -> ``optimum`` -> ``loop`` -> ``results``; ``report`` reads
``results``; ``calibrate`` builds the controller's calibration; ``errors`` the exception tree.
"""
