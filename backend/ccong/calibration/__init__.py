"""The calibration of an observed day, in parts: :mod:`.options` (bounds, weights, levers), :mod:`.observed_model`
(the model of an observed day: boundaries, ramp series, the exact-plant run and its errors), :mod:`.nlp`
(the one NLP over ``metanet.step``: variable layout, build, solve, unpack). :mod:`ccong.calibration.fit` is the
entry point (calibrate, hold-out, identifiability, the scenario of a day)."""
