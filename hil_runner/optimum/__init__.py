"""Optimum: searches over many offline runs.

``balance.py`` each run's charge-balanced start SOC (SOC iteration, MPG at NEC = 0),
``dp.py`` the dynamic-programming optimum, ``dp_rules.py`` / ``dp_rules_sim.py`` the DP
under the paper's engine on/off and mode rules, ``tune.py`` the ECMS equivalence factor,
``sweep.py`` strategies x cycles x parameters on Dask (docs/optimum.md).
Imports ``loop``, ``results`` and ``calibrate``; the command lines live in ``commands``.
"""
