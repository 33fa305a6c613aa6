"""Generators used only by the tests: made-up light-estimator observations (`observations`) and a
small analytic box room for the reconstruction (`box_room`)."""
