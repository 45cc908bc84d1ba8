# The servers are healthy again: no injected faults. Fault injection is not part of any fingerprint, so a
# resume with this file keeps every committed shard and only retries the records that failed.
fake:
  fault_kinds: []
