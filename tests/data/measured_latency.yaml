# A bi-level scenario whose plans take effect after their measured solve times (the default when no
# latency is given): sweeps must refuse it as a base (tests/test_sweep_spec.py).
name: measured_latency
duration: 1.0
controller: bilevel
latency:
  contact_implicit: -1.0
  hybrid: -1.0
