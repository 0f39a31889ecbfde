"""Commands: what ``hil-run`` calls, one module per sub-command (or pair of them).

Each module adds its sub-parser and runs it: ``run.py`` ``paper`` / ``cycle``, ``replay.py``,
``calibrate.py``, ``busload.py``, ``dp.py``, ``tune.py``, ``sweep.py``. A command puts the
layers below together (``loop``, ``results``, ``report``, ``optimum``, ``calibrate``); nothing
below imports a command.
"""
