"""``hil-run conformance``: does a controller on the bus speak the bench protocol?

The tester (:mod:`.tester`) plays the bench, runner and plant, against a controller it
did not write: it drives a short closed-loop stretch of a cycle through a fixed
schedule of plant-side faults (:mod:`.schedule`) and records every frame the controller
sends (:mod:`.trace`). Each check of the contract in docs/ecu.md is then a pure function
of that record (:mod:`.cases`), so the verdicts can be tested on hand-made records.
"""
