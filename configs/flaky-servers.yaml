# Demo of fault tolerance with the fake adapters: the captioner, condenser and judge "servers" fail 30% of
# requests transiently (retried, nothing lost) and reject 5% for good (recorded in errors/).
#   oval label demo --run-dir runs/demo-flaky --config configs/flaky-servers.yaml
#   oval status runs/demo-flaky
#   oval resume runs/demo-flaky --failed-only --config configs/healthy-servers.yaml
fake:
  fault_kinds: [captioner, condenser, judge]
  transient_failure_rate: 0.3
  transient_failures: 2
  permanent_failure_rate: 0.05
retry:
  initial_backoff_s: 0.01
  max_backoff_s: 0.1
