"""Generators and helpers used only by the tests: made-up light-estimator observations
(`observations`), a small analytic box room for the reconstruction (`box_room`), the sensor tests'
no-device check and depth tolerance (`sensors`) and a TUM folder over the shared data for the
recording tests (`recordings`)."""
